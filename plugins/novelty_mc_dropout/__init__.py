"""novelmap built-in plugin: Monte-Carlo dropout novelty through the segmenter (``mc_dropout``).

``estimator`` holds the estimator and the entropy / mutual-information maths;
the segmenter provides the stochastic forward passes
(``predict_proba_moments`` or ``predict_proba_samples``).
"""
