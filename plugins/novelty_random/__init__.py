"""novelmap built-in plugin: novelty_random."""
