"""novelmap built-in plugin: kNN novelty on segmenter embeddings (``knn``).

``estimator`` holds the estimator, ``search`` the cosine kNN backends
(torch exact, faiss flat / IVF / HNSW) that benchmarks can call on arrays.
"""
