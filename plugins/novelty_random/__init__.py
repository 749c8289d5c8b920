"""novelmap built-in plugin: the random novelty control (``random``)."""
