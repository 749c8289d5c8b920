"""Built-in acquisition rules: which flown cells are annotated under a label budget."""
