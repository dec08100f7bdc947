"""The VGG11-based appearance embedding (paper Table 1), one concept per module:

* :mod:`~msdoas.embedding.net`: the net, its cost, its model files.
* :mod:`~msdoas.embedding.training`: the N2M loss, pair sampling, Siamese training.
* :mod:`~msdoas.embedding.inference`: batched feature extraction (bf16 / compile policy).

Nothing is re-exported: the code versions (:mod:`msdoas.provenance`) follow imports, so
each importer names the submodule it uses.
"""
