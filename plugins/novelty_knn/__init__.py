"""novelmap built-in plugin: novelty_knn."""
