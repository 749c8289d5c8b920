"""novelmap built-in plugin: planners."""
