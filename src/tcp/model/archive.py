"""The model file read with bounds (issue 27): a hostile ``model.npz`` costs little memory and gets one line.

A model file is a zip of ``.npy`` members (:func:`numpy.savez`): its JSON document (a unicode scalar, the
member that :mod:`tcp.model.gated` names ``_META_KEY``) and the arrays the document names (nodes
``{<tag>: "<name>"}``, ``_ARRAY_TAG``, for member ``<name>.npy``): the names are the model format's, given
by its writer. :class:`ModelArchive` reads the document first and then only the members it names; a
member it never names is never decompressed. Before any member's data is read, its ``.npy`` header (read
from the zip member's stream) is checked:

* the dtype is a plain number, bool or text: no objects, no structured records;
* the data the header declares (shape x item size) is what the zip member holds, so a header that claims
  a (10^7, 10^6) array over a few bytes is refused before anything is allocated;
* the document holds at most :data:`MAX_DOCUMENT_CHARS` characters and nests at most
  :data:`MAX_DOCUMENT_DEPTH` levels (scanned before it is parsed);
* the arrays the document names take at most :func:`model_byte_limit` bytes together
  (:data:`MAX_MODEL_BYTES`, 512 MiB, or ``$TCP_MAX_MODEL_BYTES``); a trained model takes a few MB.

Every refusal is a :class:`ModelFileError`: one line naming the file, the member and what was wrong.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import numpy as np

from tcp.core.errors import InputError
from tcp.core.limits import MAX_MODEL_BYTES, MODEL_BYTES_ENV, positive_int_from_env

MAX_DOCUMENT_CHARS = 16 * 2**20
"""The most characters a model file's JSON document may hold (a trained model's holds tens of thousands)."""
MAX_DOCUMENT_DEPTH = 64
"""The deepest nesting of objects and lists a model file's JSON document may have (a trained model's: about 8)."""
_ARRAY_KINDS = frozenset("biufcUS")
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_OPEN, _CLOSE = np.frombuffer(b"{[", np.uint8), np.frombuffer(b"}]", np.uint8)


class ModelFileError(InputError):
    """A model file refused by its bounds or its structure: names the file and the member."""


def model_byte_limit() -> int:
    """The bound in force on a model file's named arrays: ``$TCP_MAX_MODEL_BYTES`` (a positive integer) if set,
    else :data:`MAX_MODEL_BYTES`.

    Raises
    ------
    ConfigError
        The variable is set to anything but a positive integer.
    """
    return positive_int_from_env(MODEL_BYTES_ENV, MAX_MODEL_BYTES, "bytes")


def json_depth(text: str) -> int:
    """The deepest nesting of objects and lists in a JSON text (strings skipped), found without parsing it."""
    bare = _JSON_STRING.sub('""', text).encode("utf-8", "surrogatepass")
    chars = np.frombuffer(bare, np.uint8)
    step = np.isin(chars, _OPEN).astype(np.int64) - np.isin(chars, _CLOSE)
    return int(np.cumsum(step).max(initial=0))


def array_names(node, tag: str) -> list[str]:
    """Every array name a document node refers to (``{tag: name}`` nodes), in document order."""
    out: list[str] = []
    stack = [node]
    while stack:
        value = stack.pop()
        if isinstance(value, dict):
            if set(value) == {tag}:
                out.append(str(value[tag]))
            else:
                stack.extend(reversed(list(value.values())))
        elif isinstance(value, list):
            stack.extend(reversed(value))
    return out


class ModelArchive:
    """A ``model.npz`` opened for bounded reading (a context manager).

    >>> with ModelArchive("model.npz", meta_key="__meta__") as archive:
    ...     document = archive.document()
    ...     arrays = archive.arrays(array_names(document, "__ndarray__"))

    ``meta_key`` names the member that holds the JSON document.
    """

    def __init__(self, path, meta_key: str):
        self.path = Path(path)
        self.meta_key = meta_key
        try:
            self._zip = zipfile.ZipFile(self.path)
        except (OSError, zipfile.BadZipFile, ValueError) as e:
            raise ModelFileError(
                self.path,
                f"not a tcp model file ({type(e).__name__}: {e}); expected the model.npz that `tcp train` writes",
            ) from None
        self._members = {info.filename: info for info in self._zip.infolist()}

    def __enter__(self) -> "ModelArchive":
        return self

    def __exit__(self, *exc) -> None:
        self._zip.close()

    def _refuse(self, name: str, message: str) -> ModelFileError:
        return ModelFileError(self.path, f"entry {name!r} {message}; the model file is damaged or not written by tcp")

    def has(self, name: str) -> bool:
        return f"{name}.npy" in self._members

    def _header(self, name: str) -> tuple[tuple, np.dtype, int]:
        """(shape, dtype, data bytes) of member ``<name>.npy``, from its header, checked against the member's size."""
        info = self._members.get(f"{name}.npy")
        if info is None:
            raise ModelFileError(self.path, f"the model file has no entry {name!r}, which its document names")
        try:
            with self._zip.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f"unsupported .npy format version {version}")
                header_bytes = f.tell()
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
            raise self._refuse(name, f"has no readable array header ({e})") from None
        if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
            raise self._refuse(name, f"declares dtype {dtype!r}: a model file holds plain numbers and text only")
        nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if header_bytes + nbytes != info.file_size:
            raise self._refuse(
                name,
                f"declares a {dtype} array of shape {tuple(shape)} ({nbytes} bytes) but holds "
                f"{max(info.file_size - header_bytes, 0)} bytes",
            )
        return tuple(shape), dtype, nbytes

    def _read(self, name: str) -> np.ndarray:
        try:
            with self._zip.open(f"{name}.npy") as f:
                return np.lib.format.read_array(f, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
            raise self._refuse(name, f"cannot be read ({e})") from None

    def document(self) -> dict:
        """The model's JSON document (an object), its size and depth bounded before it is parsed."""
        if not self.has(self.meta_key):
            raise ModelFileError(
                self.path,
                f"not a tcp model file: no {self.meta_key!r} entry (expected the model.npz that `tcp train` writes)",
            )
        shape, dtype, _ = self._header(self.meta_key)
        if shape != () or dtype.kind != "U":
            raise self._refuse(self.meta_key, f"must be a text scalar, got a {dtype} array of shape {shape}")
        chars = dtype.itemsize // 4
        if chars > MAX_DOCUMENT_CHARS:
            raise self._refuse(
                self.meta_key, f"declares a document of {chars} characters; at most {MAX_DOCUMENT_CHARS}"
            )
        text = str(self._read(self.meta_key)[()])
        depth = json_depth(text)
        if depth > MAX_DOCUMENT_DEPTH:
            raise self._refuse(
                self.meta_key, f"holds a document nested {depth} levels deep; at most {MAX_DOCUMENT_DEPTH}"
            )
        try:
            document = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise ModelFileError(
                self.path,
                f"not a tcp model file ({type(e).__name__}: {e}); expected the model.npz that `tcp train` writes",
            ) from None
        if not isinstance(document, dict):
            raise ModelFileError(self.path, "not a tcp model file: its metadata is not a JSON object")
        return document

    def arrays(self, names) -> dict[str, np.ndarray]:
        """The arrays ``names`` (the document's), every header checked and their total size bounded before any is read."""
        names = list(dict.fromkeys(names))
        limit, total = model_byte_limit(), 0
        for name in names:
            if name == self.meta_key:
                raise self._refuse(name, "is the document, not an array")
            shape, dtype, nbytes = self._header(name)
            if dtype.kind not in _ARRAY_KINDS:
                raise self._refuse(name, f"declares dtype {dtype}: a model array holds numbers, booleans or text")
            total += nbytes
            if total > limit:
                raise self._refuse(
                    name,
                    f"brings the model's arrays to {total} bytes (shape {shape}, {dtype}); a model "
                    f"file may hold at most {limit} bytes (${MODEL_BYTES_ENV})",
                )
        return {name: self._read(name) for name in names}


def read_model_file(path, meta_key: str, tag: str) -> tuple[dict, dict[str, np.ndarray]]:
    """``(document, arrays)`` of a model file: its JSON document and the arrays it names, read with bounds.

    Raises
    ------
    ModelFileError
        One line naming the file and the member: not a zip, no document, a document too large or too deep,
        a named entry missing, or a header whose dtype, shape or size is refused.
    """
    with ModelArchive(path, meta_key) as archive:
        document = archive.document()
        return document, archive.arrays(array_names(document, tag))
