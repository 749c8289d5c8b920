"""novelmap built-in plugin: segmenter_fcn."""
