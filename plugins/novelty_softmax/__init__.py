"""novelmap built-in plugin: novelty_softmax."""
