"""novelmap built-in plugin: normalizing-flow novelty on segmenter embeddings (``flow``).

``estimator`` holds the estimator, ``whitening`` the PCA map, ``training``
the flow and its early-stopped maximum-likelihood fit, ``frozen`` the
fitted flow's log-density in a few fused ops for scoring.
"""
