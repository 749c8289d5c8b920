"""novelmap built-in plugin: worlds."""
