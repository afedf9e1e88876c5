"""outcome-bottleneck's file formats, numpy only: the bottom layer of the Python side.

* :mod:`obdata.dataset`: the corpus format of docs/dataset.md (npz shards + ``manifest.json``),
  its one reader (:func:`~obdata.dataset.load_dataset`, :func:`~obdata.dataset.load_fold`) and its
  one writer (:func:`~obdata.dataset.write_npz`, :func:`~obdata.dataset.write_manifest`);
* :mod:`obdata.bundle`: the bundle's ``manifest.json`` (the sha256 of every file) and the bundle hash
  a calibration is tied to;
* :mod:`obdata.runs`: the names of a training run folder's files and the checkpoint's keys;
* :mod:`obdata.jsonfloat`: the JSON spelling of non-finite floats (``"nan"``, ``"inf"``, ``"-inf"``).

obsim and obtrain import it; it imports neither, nor MuJoCo, torch or the bindings
(``tests/test_layers.py`` runs it with numpy alone on the path).
"""

__version__ = "0.1.0"
