"""Reading HDF5 files safely (features, maps, triplanes): nothing but the file itself, nothing it does not hold.

HDF5 can make a dataset of another file's bytes (external raw storage), of other HDF5 files
(virtual datasets), or link to objects elsewhere (external links), so a reader that follows them
reads `/etc/passwd` as features. tritex writes none of these, nor soft links, so `open_hdf5`
refuses them all, for every object in the file, before a byte of data is read; and filters that
would load a plugin library. A dataset can also declare a shape far beyond the bytes it stores
(chunks never written read as the fill value, and a compressed chunk of zeros expands a thousand
times), so a file of a few KB asks for gigabytes: `read_array` checks a dataset's type and shape,
and that its data is in the file, before reading it.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from tritex.runtime.errors import MeshError

# HDF5's own filters (deflate, shuffle, fletcher32, szip, n-bit, scale-offset); any other id is a plugin.
BUILTIN_FILTERS = {1, 2, 3, 4, 5, 6}
# How far a compressed dataset may expand: float data compresses 2-4x; a thousandfold is a bomb.
MAX_EXPANSION = 100


@contextlib.contextmanager
def open_hdf5(path, what: str = "HDF5 file"):
    """`path` opened read-only once every link and dataset in it passed `_check_object`.

    MeshError names the file (and the object) on anything refused; `what` names the kind of file
    in the message for a file HDF5 cannot open, and for any other error the reader's block raises (a
    missing attribute, a wrong type): every reader's one line, whatever breaks inside it.
    """
    import h5py

    path = Path(path)
    try:
        handle = h5py.File(path, "r")
    except Exception as exc:  # OSError for a file that is not HDF5, others for broken ones
        raise MeshError(path, f"not a readable {what} ({type(exc).__name__})") from None
    with handle:
        size = os.path.getsize(path)
        problems: list[str] = []

        def check(name, link):
            problems.extend(_link_problem(handle, name, link, size))

        try:
            handle.visititems_links(check)
        except Exception as exc:  # a broken object header
            raise MeshError(path, f"not a readable {what} ({type(exc).__name__})") from None
        if problems:
            raise MeshError(path, problems[0])
        try:
            yield handle
        except MeshError:
            raise
        except Exception as exc:
            raise MeshError(path, f"not a readable {what} ({type(exc).__name__})") from None


def _link_problem(handle, name: str, link, file_size: int) -> list[str]:
    import h5py

    if isinstance(link, h5py.ExternalLink):
        return [f"'/{name}' is an external link to {link.filename}:{link.path}; tritex reads nothing outside the file"]
    if isinstance(link, h5py.SoftLink):
        return [f"'/{name}' is a soft link to {link.path}; tritex writes none and reads none"]
    if not isinstance(link, h5py.HardLink):
        return [f"'/{name}' is a link of an unknown kind; tritex reads nothing outside the file"]
    obj = handle.get(name)
    return _dataset_problems(obj, name, file_size) if isinstance(obj, h5py.Dataset) else []


def _dataset_problems(ds, name: str, file_size: int) -> list[str]:
    """What makes a dataset read other files, load a plugin, or claim more than it stores."""
    if ds.is_virtual:
        return [f"dataset '/{name}' is a virtual dataset (it reads other files); tritex reads nothing outside the file"]
    if ds.external:
        return [f"dataset '/{name}' keeps its data in external file {ds.external[0][0]!r}; tritex reads nothing outside the file"]
    plist = ds.id.get_create_plist()
    filters = [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]
    unknown = [f for f in filters if f not in BUILTIN_FILTERS]
    if unknown:
        return [f"dataset '/{name}' uses HDF5 filter {unknown[0]}, which would load a plugin; tritex reads only HDF5's own filters"]
    declared = int(ds.size) * ds.dtype.itemsize
    stored = ds.id.get_storage_size()
    allowed = min(stored, file_size) * (MAX_EXPANSION if filters else 1)
    if declared > allowed:
        return [f"dataset '/{name}' declares shape {ds.shape} ({declared:,} bytes) but stores {stored:,} bytes "
                "in the file; its data is not there"]
    return []


def dataset_shape(handle, name: str, path) -> tuple:
    """The shape of dataset `name`, read from its header; MeshError when there is none."""
    import h5py

    obj = handle.get(name)
    if not isinstance(obj, h5py.Dataset):
        raise MeshError(path, f"has no {name!r} dataset")
    return obj.shape


def read_array(handle, name: str, path, shape: tuple, kinds: str = "fiub") -> np.ndarray:
    """Dataset `name` after its type and shape are checked: `shape` holds a size or None (any) per axis.

    The sizes the caller expects come from the file's other datasets or the mesh they describe,
    so a dataset is read only at the size its mesh gives it.
    """
    import h5py

    obj = handle.get(name)
    if not isinstance(obj, h5py.Dataset):
        raise MeshError(path, f"has no {name!r} dataset")
    if obj.dtype.kind not in kinds:
        raise MeshError(path, f"dataset {name!r} holds {obj.dtype}, not numbers")
    if len(obj.shape) != len(shape) or any(want is not None and want != got for want, got in zip(shape, obj.shape)):
        expected = "(" + ", ".join("any" if s is None else f"{s:,}" for s in shape) + ")"
        raise MeshError(path, f"dataset {name!r} has shape {obj.shape}, expected {expected}")
    return obj[()]


def read_attrs(obj) -> dict:
    """An object's attributes as plain Python values (text decoded, numpy scalars unwrapped)."""
    out = {}
    for key, value in obj.attrs.items():
        if isinstance(value, bytes):
            value = value.decode(errors="replace")
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out
