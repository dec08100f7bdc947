"""The MS-DoAS head (paper Sec. 3.1, 4), one concept per module:

* :mod:`~msdoas.head.inputs`: the parameter-free inputs (evidence, coherence elements).
* :mod:`~msdoas.head.model`: the LSTM and contrast layers, the head's model files.
* :mod:`~msdoas.head.training`: Algorithm 1, batched scoring, the stage entry ``fit_head``.

Nothing is re-exported: the code versions (:mod:`msdoas.provenance`) follow imports, so
each importer names the submodule it uses.
"""
