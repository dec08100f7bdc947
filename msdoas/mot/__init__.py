"""MOTChallenge data: the files, the sequences they form, and a submission.

* :mod:`msdoas.mot.formats`: strict readers and writers of seqinfo.ini, gt, det and results.
* :mod:`msdoas.mot.sequences`: frame ranges and halves, sequence folders, discovery, dedup.
* :mod:`msdoas.mot.submission`: the zip of results files the MOTChallenge server takes.
"""
