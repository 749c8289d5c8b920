"""novelmap built-in plugin: softmax-confidence novelty baseline (``softmax``)."""
