"""novelmap built-in plugin: novelty_flow."""
