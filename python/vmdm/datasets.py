"""Dataset converters that are simpler in Python: HumanAct12's pickle.

``humanact12poses.pkl`` (as distributed with ACTOR / MDM) is a pickled dict::

    {"poses": [ (F, 72) float axis-angle SMPL poses, ... ],
     "joints3D": [ (F, 24, 3) joint positions, ... ],      # optional here
     "y": [ action id 0..11, ... ]}

Unpickling runs code chosen by the file, so it goes through :class:`RestrictedUnpickler`, which
admits only numpy's array/dtype/scalar reconstruction and plain builtin containers and values,
checks what numpy's ``__setstate__`` gets, and raises :class:`RestrictedPickleError` (a
``pickle.UnpicklingError`` and a ``ValueError``) naming the file for anything else
(``os.system``, ``builtins.eval``, ``numpy.load``, ...) and for malformed or oversized streams.
``scripts/fuzz_pickle.py`` fuzzes it (docs/fuzzing.md, "Pickle path").

:func:`convert_humanact12` writes the clips as a vMDM motion collection (.npz, keys in
``cpp/include/vmdm/data/motion_io.h``), which ``vmdm prepare --source humanact12`` reads::

    /usr/bin/python3 -m vmdm.datasets humanact12 --input humanact12poses.pkl --out clips.npz

Axes: HumanAct12 was captured in camera coordinates, whose "up" is not vMDM's +Y. The up axis
is detected from the data (``up="auto"``): the axis among +-X, +-Y, +-Z along which the head sits
highest above the ankles on average, and the whole clip (root rotation, root position, joints)
is turned by the rotation that takes it to +Y. ``up`` may also name the axis ("y", "-y", "z",
"-z", "x", "-x"). The root position is the pelvis of ``joints3D`` (zero when the file has none).
"""
import argparse
import io
import json
import os
import pickle
import re
import struct
import sys
import tempfile
import warnings
from collections import OrderedDict

import numpy as np

HUMANACT12_ACTIONS = (
    "warm_up", "walk", "run", "jump", "drink", "lift_dumbbell",
    "sit", "eat", "turn_steering_wheel", "phone", "boxing", "throw",
)

class DatasetFileError(ValueError):
    """A dataset file that cannot be read (malformed, truncated, unsupported or unsafe); the
    message starts with the file's name."""


class RestrictedPickleError(DatasetFileError, pickle.UnpicklingError):
    """A pickle the restricted unpickler refuses: a global outside its allowlist (a command or a
    gadget), an opcode it does not run, a malformed stream or one over its limits."""


# Limits: a real humanact12poses.pkl is ~4 levels deep, has 3 dict keys and ~10^5 opcodes.
MAX_DEPTH = 64              # nesting of containers (CPython hashes nested tuples recursively in C)
MAX_HASHED_ITEMS = 20_000   # dict keys + set items (colliding int keys make inserts quadratic)
MAX_OPCODES = 5_000_000     # opcodes run (the pure-Python unpickler does ~2 per microsecond)
MAX_FILE_BYTES = 2 << 30
_MAX_DIMS = 32
_DTYPE_KINDS = "biufcSUO"   # bool, ints, floats, complex, bytes, str, objects: no void/records/datetimes
_ENCODINGS = ("latin1", "latin-1", "utf-8", "utf8", "ascii")

try:  # numpy >= 2 moved numpy.core to numpy._core
    from numpy._core import multiarray as _np_multiarray
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _np_multiarray


class _Token:
    """Stands for a class that the pickle may name (numpy.ndarray for _reconstruct) but not call."""

    def __init__(self, name):
        self.name = name

    def __repr__(self):
        return f"<{self.name} (not callable in a restricted pickle)>"


_NDARRAY = _Token("numpy.ndarray")


class _Global:
    """What find_class hands out: one of the unpickler's checked constructors, never a real global."""

    __slots__ = ("name", "fn")

    def __init__(self, name, fn):
        self.name, self.fn = name, fn

    def __repr__(self):
        return f"<restricted {self.name}>"


def _is_int(x):
    return type(x) is int


def _short(x, n=80):
    try:
        s = str(x)
    except Exception:  # a str() of a strange object must not hide the real error
        s = type(x).__name__
    return s if len(s) <= n else s[:n] + "..."


class RestrictedUnpickler(pickle._Unpickler):
    """An unpickler that cannot run code chosen by the file.

    It runs the pure-Python unpickler's opcode loop over the file's bytes, with these changes:

    * ``find_class`` never imports anything: the few names numpy's and Python's pickles of arrays
      and plain values use (``numpy.core.multiarray._reconstruct``/``scalar``,
      ``numpy.core.numeric._frombuffer``, ``numpy.dtype``, ``_codecs.encode``, builtin
      containers and numbers, ``collections.OrderedDict``) map to checked constructors here;
      every other global (``os.system``, ``builtins.eval``, ``numpy.load``, ``copyreg``,
      ``functools.partial``, ...) raises :class:`RestrictedPickleError`.
    * ``numpy.ndarray`` is a token: it may only be handed to ``_reconstruct``, not called.
    * BUILD (``__setstate__``) runs only on the arrays and dtypes this load made, once each, and
      its state is checked first: plain dtypes (no records, sub-arrays or metadata) whose size,
      alignment and flags the state may not change; arrays whose data is exactly as long as the
      shape says. (numpy 1.24's own ``__setstate__`` crashes the process on an object array whose
      list is shorter than its shape, or on an object dtype whose flags were cleared.)
    * NEWOBJ/OBJ/INST, persistent ids, the copyreg extension registry and out-of-band buffers
      are refused; APPEND/SETITEM/ADDITEMS only work on lists/dicts/sets; REDUCE takes a tuple.
    * Limits: nesting depth, dict/set entries, opcodes, lengths no longer than the file.

    Errors are :class:`RestrictedPickleError` naming the file (``name``).
    """

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, data, name="<pickle>"):
        super().__init__(io.BytesIO(data), encoding="latin1")
        self._name = name
        self._size = len(data)
        self._depth = {}    # id -> (depth, obj): containers made by this load (kept alive here)
        self._fresh = {}    # id -> (kind, obj): arrays/dtypes made here and not BUILT yet
        self._dtypes = {}   # id -> dtype: the dtypes made here (the only ones arrays may use)
        self._hashed = 0

    # -- helpers --------------------------------------------------------------------------
    def _err(self, msg):
        return RestrictedPickleError(f"{self._name}: {msg}")

    def _d(self, x):
        e = self._depth.get(id(x))
        return e[0] if e is not None and e[1] is x else 0

    def _made(self, obj, depth):
        if depth > MAX_DEPTH:
            raise self._err(f"containers nested deeper than {MAX_DEPTH} levels")
        self._depth[id(obj)] = (depth, obj)
        return obj

    def _grow(self, container, items):
        self._made(container, max(self._d(container), 1 + max(map(self._d, items), default=0)))

    def _count(self, n):
        self._hashed += n
        if self._hashed > MAX_HASHED_ITEMS:
            raise self._err(f"more than {MAX_HASHED_ITEMS} dict/set entries")

    def _need(self, obj, types, what):
        if type(obj) not in types:
            raise self._err(f"{what} on a {type(obj).__name__} (only {'/'.join(t.__name__ for t in types)})")

    def _shape(self, shape, what):
        if type(shape) is not tuple or len(shape) > _MAX_DIMS or not all(_is_int(s) and s >= 0 for s in shape):
            raise self._err(f"{what}: a shape must be a tuple of at most {_MAX_DIMS} non-negative ints, got {_short(shape)}")
        n = 1
        for s in shape:
            n *= s
        return n

    def _our_dtype(self, d, what):
        if self._dtypes.get(id(d)) is not d:
            raise self._err(f"{what}: expected a numpy.dtype made by this pickle, got {_short(type(d).__name__)}")
        return d

    # -- the opcode loop ------------------------------------------------------------------
    def load(self):
        self._unframer = pickle._Unframer(self._file_read, self._file_readline)
        self.read = self._unframer.read
        self.readinto = self._unframer.readinto
        self.readline = self._unframer.readline
        self.metastack = []
        self.stack = []
        self.append = self.stack.append
        self.proto = 0
        read, dispatch, ops = self.read, self.dispatch, 0
        try:
            while True:
                key = read(1)
                if not key:
                    raise self._err("truncated (no STOP opcode)")
                op = dispatch.get(key[0])
                if op is None:
                    raise self._err(f"invalid opcode {key!r}")
                ops += 1
                if ops > MAX_OPCODES:
                    raise self._err(f"more than {MAX_OPCODES} opcodes")
                op(self)
        except pickle._Stop as stop:  # like pickle.loads, what is left on the stack is dropped
            return stop.value

    def find_class(self, module, name):
        fn = _GLOBALS.get((module, name))
        if fn is None:
            raise self._err(f"refusing to load global '{_short(module)}.{_short(name)}': this file may only "
                            "hold numpy arrays and plain builtin values (restricted unpickler)")
        if fn == "ndarray":
            return _NDARRAY
        return _Global(f"{module}.{name}", getattr(self, fn))

    def persistent_load(self, pid):
        raise self._err("refusing persistent references in a restricted pickle")

    # -- containers (depth and entry counts) ----------------------------------------------
    def load_tuple(self):
        items = self.pop_mark()
        self.append(self._made(tuple(items), 1 + max(map(self._d, items), default=0)))

    def load_tuple1(self):
        t = (self.stack[-1],)
        self.stack[-1] = self._made(t, 1 + self._d(t[0]))

    def load_tuple2(self):
        t = (self.stack[-2], self.stack[-1])
        del self.stack[-1]
        self.stack[-1] = self._made(t, 1 + max(map(self._d, t)))

    def load_tuple3(self):
        t = (self.stack[-3], self.stack[-2], self.stack[-1])
        del self.stack[-2:]
        self.stack[-1] = self._made(t, 1 + max(map(self._d, t)))

    def load_empty_list(self):
        self.append(self._made([], 1))

    def load_empty_dictionary(self):
        self.append(self._made({}, 1))

    def load_empty_set(self):
        self.append(self._made(set(), 1))

    def load_list(self):
        items = self.pop_mark()
        self.append(self._made(items, 1 + max(map(self._d, items), default=0)))

    def load_dict(self):
        items = self.pop_mark()
        if len(items) % 2:
            raise self._err("DICT with an odd number of items")
        self._count(len(items) // 2)
        d = {}
        for i in range(0, len(items), 2):
            d[items[i]] = items[i + 1]
        self.append(self._made(d, 1 + max(map(self._d, items), default=0)))

    def load_frozenset(self):
        items = self.pop_mark()
        self._count(len(items))
        self.append(self._made(frozenset(items), 1 + max(map(self._d, items), default=0)))

    def load_append(self):
        value = self.stack.pop()
        lst = self.stack[-1]
        self._need(lst, (list,), "APPEND")
        lst.append(value)
        self._grow(lst, (value,))

    def load_appends(self):
        items = self.pop_mark()
        lst = self.stack[-1]
        self._need(lst, (list,), "APPENDS")
        lst.extend(items)
        self._grow(lst, items)

    def load_setitem(self):
        value = self.stack.pop()
        key = self.stack.pop()
        d = self.stack[-1]
        self._need(d, (dict, OrderedDict), "SETITEM")
        self._count(1)
        d[key] = value
        self._grow(d, (key, value))

    def load_setitems(self):
        items = self.pop_mark()
        d = self.stack[-1]
        self._need(d, (dict, OrderedDict), "SETITEMS")
        if len(items) % 2:
            raise self._err("SETITEMS with an odd number of items")
        self._count(len(items) // 2)
        for i in range(0, len(items), 2):
            d[items[i]] = items[i + 1]
        self._grow(d, items)

    def load_additems(self):
        items = self.pop_mark()
        s = self.stack[-1]
        self._need(s, (set,), "ADDITEMS")
        self._count(len(items))
        s.update(items)
        self._grow(s, items)

    def load_bytearray8(self):
        n, = struct.unpack("<Q", self.read(8))
        if n > self._size:
            raise self._err(f"BYTEARRAY8 of {n} bytes in a {self._size}-byte file")
        b = bytearray(n)
        self.readinto(b)
        self.append(b)

    # -- calls ----------------------------------------------------------------------------
    def load_reduce(self):
        args = self.stack.pop()
        func = self.stack[-1]
        if type(func) is not _Global:
            raise self._err(f"REDUCE may only call the allowed constructors, not {_short(func)}")
        if type(args) is not tuple:
            raise self._err(f"REDUCE arguments must be a tuple, got {type(args).__name__}")
        self.stack[-1] = self._made(func.fn(*args), max(1, self._d(args)))

    def load_build(self):
        state = self.stack.pop()
        inst = self.stack[-1]
        entry = self._fresh.pop(id(inst), None)
        if entry is None or entry[1] is not inst:
            raise self._err(f"BUILD (__setstate__) on a {type(inst).__name__}: only the arrays and dtypes "
                            "this pickle makes may be built, once each")
        if entry[0] == "dtype":
            self._build_dtype(inst, state)
        else:
            self._build_array(inst, state)
        self._grow(inst, (state,))

    def _build_dtype(self, d, state):
        if type(state) is not tuple or len(state) not in (8, 9):
            raise self._err(f"numpy.dtype state must be a tuple of 8 or 9 items, got {_short(state)}")
        version, endian, sub, names, fields, elsize, alignment, flags = state[:8]
        if version not in (3, 4) or type(version) is not int:
            raise self._err(f"numpy.dtype state version {_short(version)} is not supported")
        if sub is not None or names is not None or fields is not None or (len(state) == 9 and state[8] is not None):
            raise self._err("structured, sub-array or metadata dtypes are not supported")
        if endian not in ("<", ">", "|", "=") or (endian in "<>" and (d.itemsize == 1 or d.kind in "SOb")):
            raise self._err(f"byte order {_short(endian)!s} for dtype {d.str}")
        if not (_is_int(elsize) and elsize in (-1, d.itemsize) and _is_int(alignment)
                and alignment in (-1, d.alignment) and _is_int(flags) and flags == d.flags):
            raise self._err(f"numpy.dtype state may not change the size, alignment or flags of {d.str}")
        before = (d.kind, d.itemsize, d.alignment, d.flags, d.hasobject)
        d.__setstate__(state)
        if (d.kind, d.itemsize, d.alignment, d.flags, d.hasobject) != before:  # pragma: no cover - numpy guard
            raise self._err("numpy.dtype state changed the dtype's layout")

    def _build_array(self, a, state):
        if type(state) is not tuple or len(state) not in (4, 5):
            raise self._err(f"numpy.ndarray state must be a tuple of 4 or 5 items, got {_short(type(state).__name__)}")
        if len(state) == 5:
            if state[0] != 1 or type(state[0]) is not int:
                raise self._err(f"numpy.ndarray state version {_short(state[0])} is not supported")
            shape, dtype, fortran, raw = state[1:]
        else:
            shape, dtype, fortran, raw = state
        n = self._shape(shape, "numpy.ndarray")
        self._our_dtype(dtype, "numpy.ndarray")
        if type(fortran) not in (bool, int) or fortran not in (0, 1):
            raise self._err("numpy.ndarray state: is_fortran must be a bool")
        if dtype.hasobject:
            if type(raw) is not list or len(raw) != n:
                raise self._err(f"object array of {n} elements needs a list of {n} items")
        else:
            if type(raw) is str:  # Python 2 pickles: bytes read as latin-1 text
                raw = raw.encode("latin1")
            if type(raw) not in (bytes, bytearray) or len(raw) != n * dtype.itemsize:
                raise self._err(f"array data of {len(raw) if type(raw) in (bytes, bytearray) else type(raw).__name__} "
                                f"bytes for {n} elements of {dtype.str}")
            state = (1, shape, dtype, bool(fortran), bytes(raw))
        a.__setstate__(state)

    # -- the allowed globals ----------------------------------------------------------------
    def _g_reconstruct(self, subtype, shape, code):
        if subtype is not _NDARRAY:
            raise self._err(f"_reconstruct may only make numpy.ndarray, not {_short(subtype)}")
        if self._shape(shape, "_reconstruct") != 0 or type(code) not in (bytes, str) or len(code) > 8:
            raise self._err("_reconstruct: expected an empty placeholder array (numpy writes shape (0,), b'b')")
        a = np.ndarray((0,), np.int8)
        self._fresh[id(a)] = ("array", a)
        return a

    def _g_dtype(self, obj, align=False, copy=True):
        if type(obj) is bytes:
            obj = obj.decode("latin1")
        if (type(obj) is not str or not re.fullmatch(r"[<>|=]?[A-Za-z?][0-9]{0,9}", obj)
                or type(align) not in (bool, int) or type(copy) not in (bool, int)):
            raise self._err(f"numpy.dtype: only simple type codes like 'f8' are allowed, got {_short(obj)!s}")
        d = np.dtype(obj, bool(align), True)  # always a copy: numpy's shared builtin dtypes are never built
        if (d.fields is not None or d.subdtype is not None or d.kind not in _DTYPE_KINDS or d.metadata
                or not 0 < d.itemsize <= (1 << 24)):
            raise self._err(f"numpy.dtype {obj!r} is not supported (only bool, numbers, bytes, str, objects)")
        self._dtypes[id(d)] = d
        self._fresh[id(d)] = ("dtype", d)
        return d

    def _g_scalar(self, dtype, data=None):
        self._our_dtype(dtype, "numpy scalar")
        if type(data) is str:
            data = data.encode("latin1")
        if dtype.hasobject or type(data) is not bytes or len(data) != dtype.itemsize:
            raise self._err(f"numpy scalar of {dtype.str} needs {dtype.itemsize} bytes")
        return _np_multiarray.scalar(dtype, data)

    def _g_frombuffer(self, buf, dtype, shape, order="C"):
        self._our_dtype(dtype, "_frombuffer")
        n = self._shape(shape, "_frombuffer")
        if dtype.hasobject or type(buf) not in (bytes, bytearray) or len(buf) != n * dtype.itemsize or order not in ("C", "F"):
            raise self._err(f"_frombuffer: {n} elements of {dtype.str} need {n * dtype.itemsize} bytes in order C or F")
        return np.frombuffer(buf, dtype=dtype).reshape(shape, order=order)

    def _g_encode(self, obj, encoding="utf-8", errors="strict"):
        if type(obj) is not str or encoding not in _ENCODINGS or errors != "strict":
            raise self._err("_codecs.encode: only text to latin-1/utf-8/ascii bytes")
        return obj.encode(encoding)

    def _container(self, ctor, args, hashed):
        if len(args) > 1 or (args and type(args[0]) not in (list, tuple, set, frozenset, dict, str, bytes, bytearray)):
            raise self._err(f"{ctor.__name__}() only of a list, tuple, set, dict, str or bytes here")
        if hashed and args:
            self._count(len(args[0]))
        return ctor(*args)

    def _g_list(self, *a): return self._container(list, a, False)          # noqa: E704
    def _g_tuple(self, *a): return self._container(tuple, a, False)        # noqa: E704
    def _g_set(self, *a): return self._container(set, a, True)             # noqa: E704
    def _g_frozenset(self, *a): return self._container(frozenset, a, True)  # noqa: E704
    def _g_dict(self, *a): return self._container(dict, a, True)           # noqa: E704
    def _g_ordered_dict(self, *a): return self._container(OrderedDict, a, True)  # noqa: E704

    def _simple(self, ctor, args, types, most):
        if len(args) > most or not all(type(x) in types for x in args):
            raise self._err(f"{ctor.__name__}() only of {', '.join(t.__name__ for t in types)} here")
        return ctor(*args)

    def _g_int(self, *a):
        if len(a) == 2 and type(a[0]) not in (str, bytes):
            raise self._err("int() with a base only of text")
        return self._simple(int, a, (int, float, str, bytes, bool), 2)

    def _g_float(self, *a): return self._simple(float, a, (int, float, str, bytes, bool), 1)       # noqa: E704
    def _g_complex(self, *a): return self._simple(complex, a, (int, float, str, bool, complex), 2)  # noqa: E704
    def _g_bool(self, *a): return self._simple(bool, a, (int, float, str, bytes, bool, type(None)), 1)  # noqa: E704
    def _g_slice(self, *a): return self._simple(slice, a, (int, type(None)), 3)                     # noqa: E704
    def _g_range(self, *a): return self._simple(range, a, (int,), 3)                                 # noqa: E704

    def _g_str(self, *a):
        if len(a) <= 1:
            return self._simple(str, a, (str, int, float, bool), 1)
        if type(a[0]) not in (bytes, bytearray) or a[1] not in _ENCODINGS or a[2:] not in ((), ("strict",)):
            raise self._err("str(bytes, encoding) only with latin-1/utf-8/ascii")
        return str(*a)

    def _bytes_like(self, ctor, a):
        if len(a) == 2 and type(a[0]) is str and a[1] in _ENCODINGS:
            return ctor(*a)
        if len(a) > 1 or (a and type(a[0]) not in (bytes, bytearray, list, tuple)):  # never an int: bytes(10**12)
            raise self._err(f"{ctor.__name__}() only of bytes, a list of ints or text with an encoding here")
        return ctor(*a)

    def _g_bytes(self, *a): return self._bytes_like(bytes, a)          # noqa: E704
    def _g_bytearray(self, *a): return self._bytes_like(bytearray, a)  # noqa: E704


def _refusing(what):
    def op(self):
        raise self._err(f"refusing {what} in a restricted pickle")
    return op


_D = RestrictedUnpickler.dispatch
for _op, _fn in [(pickle.TUPLE, "load_tuple"), (pickle.TUPLE1, "load_tuple1"), (pickle.TUPLE2, "load_tuple2"),
                 (pickle.TUPLE3, "load_tuple3"), (pickle.EMPTY_LIST, "load_empty_list"),
                 (pickle.EMPTY_DICT, "load_empty_dictionary"), (pickle.EMPTY_SET, "load_empty_set"),
                 (pickle.LIST, "load_list"), (pickle.DICT, "load_dict"), (pickle.FROZENSET, "load_frozenset"),
                 (pickle.APPEND, "load_append"), (pickle.APPENDS, "load_appends"), (pickle.SETITEM, "load_setitem"),
                 (pickle.SETITEMS, "load_setitems"), (pickle.ADDITEMS, "load_additems"),
                 (pickle.BYTEARRAY8, "load_bytearray8"), (pickle.REDUCE, "load_reduce"), (pickle.BUILD, "load_build")]:
    _D[_op[0]] = getattr(RestrictedUnpickler, _fn)
for _op, _what in [(pickle.NEWOBJ, "NEWOBJ (class instances)"), (pickle.NEWOBJ_EX, "NEWOBJ_EX (class instances)"),
                   (pickle.OBJ, "OBJ (class instances)"), (pickle.INST, "INST (class instances)"),
                   (pickle.PERSID, "persistent references"), (pickle.BINPERSID, "persistent references"),
                   (pickle.EXT1, "copyreg extension codes"), (pickle.EXT2, "copyreg extension codes"),
                   (pickle.EXT4, "copyreg extension codes"), (pickle.NEXT_BUFFER, "out-of-band buffers"),
                   (pickle.READONLY_BUFFER, "out-of-band buffers")]:
    _D[_op[0]] = _refusing(_what)
del _D, _op, _fn, _what

# (module, name) -> the RestrictedUnpickler method that stands for it ("ndarray": the token).
_GLOBALS = {}
for _m in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _GLOBALS[(_m, "_reconstruct")] = "_g_reconstruct"
    _GLOBALS[(_m, "scalar")] = "_g_scalar"
for _m in ("numpy.core.numeric", "numpy._core.numeric"):
    _GLOBALS[(_m, "_frombuffer")] = "_g_frombuffer"
_GLOBALS[("numpy", "ndarray")] = "ndarray"
_GLOBALS[("numpy", "dtype")] = "_g_dtype"
_GLOBALS[("_codecs", "encode")] = "_g_encode"  # protocols 0-2 store bytes as _codecs.encode(text, 'latin1')
_GLOBALS[("collections", "OrderedDict")] = "_g_ordered_dict"
for _m in ("builtins", "__builtin__"):
    for _n in ("list", "tuple", "set", "frozenset", "dict", "int", "float", "complex", "bool", "str",
               "bytes", "bytearray", "slice", "range"):
        _GLOBALS[(_m, _n)] = "_g_" + _n
_GLOBALS.update({("__builtin__", "xrange"): "_g_range", ("__builtin__", "unicode"): "_g_str",  # Python 2 names
                 ("__builtin__", "long"): "_g_int"})
del _m, _n

# What a malformed stream makes the opcode loop raise; turned into RestrictedPickleError. Memory
# and recursion errors are not here: the limits above must keep them from happening.
_MALFORMED = (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError,
              struct.error, OverflowError)


def restricted_loads(data, name="<pickle>"):
    """Unpickles ``data`` (bytes) with :class:`RestrictedUnpickler`; ``name`` starts every error."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"restricted_loads takes bytes, got {type(data).__name__}")
    with warnings.catch_warnings():  # numpy/codecs deprecation warnings must not become other errors
        warnings.simplefilter("ignore")
        try:
            return RestrictedUnpickler(bytes(data), name).load()
        except RestrictedPickleError:
            raise
        except _MALFORMED as e:
            raise RestrictedPickleError(f"{name}: not a valid pickle of numpy arrays and builtin values "
                                        f"({type(e).__name__}: {_short(e, 200)})") from e


def restricted_load(path):
    """Unpickles the file ``path`` with :class:`RestrictedUnpickler` (errors name the file)."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size > MAX_FILE_BYTES:
            raise RestrictedPickleError(f"{path}: {size} bytes, more than the {MAX_FILE_BYTES} a pickle may have here")
        data = f.read()
    return restricted_loads(data, name=str(path))


# rotation taking each axis to +Y (columns act on column vectors)
_UP_ROTATIONS = {
    "y": np.eye(3),
    "-y": np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float),   # Rx(180)
    "z": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float),     # Rx(-90): (x, y, z) -> (x, z, -y)
    "-z": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float),    # Rx(90)
    "x": np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float),     # Rz(90)
    "-x": np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float),    # Rz(-90)
}
_HEAD, _ANKLES = 15, (7, 8)


def detect_up(joints):
    """The axis name ("y", "-z", ...) along which the head is highest above the ankles, (..., 24, 3)."""
    j = np.asarray(joints, float).reshape(-1, joints.shape[-2], 3)
    up = (j[:, _HEAD] - j[:, list(_ANKLES)].mean(1)).mean(0)
    k = int(np.argmax(np.abs(up)))
    return ("-" if up[k] < 0 else "") + "xyz"[k]


def _rotate_root(poses, R):
    """Left-multiplies every frame's root rotation (axis-angle, (F, 24, 3)) by R."""
    from . import _core  # C++ conversions: one implementation of each (SPEC §2)
    root = _core.axis_angle_to_matrix(np.ascontiguousarray(poses[:, 0], dtype=np.float64))
    poses = poses.copy()
    poses[:, 0] = _core.matrix_to_axis_angle(np.einsum("ij,fjk->fik", R, root))
    return poses


def _float_array(x, where):
    """A finite float64 array from a numeric ndarray or a nested list/tuple of numbers."""
    if isinstance(x, np.ndarray) and x.dtype.kind not in "biuf":
        raise DatasetFileError(f"{where}: expected numbers, got an array of {x.dtype}")
    if not isinstance(x, (np.ndarray, list, tuple)):
        raise DatasetFileError(f"{where}: expected an array of numbers, got {type(x).__name__}")
    with warnings.catch_warnings(), np.errstate(all="ignore"):  # overflow to inf is caught below
        warnings.simplefilter("ignore")
        try:
            a = np.asarray(x, dtype=np.float64)
        except (ValueError, TypeError, OverflowError) as e:
            raise DatasetFileError(f"{where}: expected an array of numbers ({_short(e)})") from None
    if not np.isfinite(a).all():
        raise DatasetFileError(f"{where}: holds NaN or infinite values")
    return a


def _action_id(a, where):
    if isinstance(a, np.ndarray) and a.size == 1 and a.dtype.kind in "iu":
        a = a.reshape(-1)[0]
    if isinstance(a, (int, np.integer)) and not isinstance(a, (bool, np.bool_)):
        return int(a)
    raise DatasetFileError(f"{where}: expected an integer action id, got {_short(type(a).__name__)}")


def parse_humanact12(data, name="humanact12poses.pkl"):
    """The clips of a humanact12poses.pkl held in ``data`` (bytes): a list of (poses (F, 24, 3),
    joints (F, 24, 3) or None, action id). Errors are :class:`DatasetFileError` naming ``name``."""
    obj = restricted_loads(data, name)
    if not isinstance(obj, dict) or "poses" not in obj or "y" not in obj:
        raise DatasetFileError(f"{name}: expected a dict with 'poses' and 'y' (humanact12poses.pkl)")
    poses_list, actions, joints_list = obj["poses"], obj["y"], obj.get("joints3D")
    seq = (list, tuple, np.ndarray)
    if not isinstance(poses_list, seq) or not isinstance(actions, seq) or not (joints_list is None or isinstance(joints_list, seq)):
        raise DatasetFileError(f"{name}: 'poses', 'y' and 'joints3D' must be lists")
    if len(poses_list) != len(actions) or (joints_list is not None and len(joints_list) != len(poses_list)):
        raise DatasetFileError(f"{name}: 'poses', 'y' and 'joints3D' must have one entry per clip")
    clips = []
    for i in range(len(poses_list)):
        p = _float_array(poses_list[i], f"{name}: clip {i}: poses")
        if p.ndim == 2 and p.shape[1] == 72:
            p = p.reshape(-1, 24, 3)
        if p.ndim != 3 or p.shape[1:] != (24, 3) or p.shape[0] == 0:
            raise DatasetFileError(f"{name}: clip {i}: expected poses (F, 72) with F >= 1, got {p.shape}")
        joints = None
        if joints_list is not None:
            joints = _float_array(joints_list[i], f"{name}: clip {i}: joints3D")
            if joints.shape != p.shape:
                raise DatasetFileError(f"{name}: clip {i}: expected joints3D ({p.shape[0]}, 24, 3), got {joints.shape}")
        clips.append((p, joints, _action_id(actions[i], f"{name}: clip {i}: y")))
    if not clips:
        raise DatasetFileError(f"{name}: no clips")
    return clips


def read_humanact12(pkl_path):
    """:func:`parse_humanact12` of the file ``pkl_path``."""
    with open(pkl_path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size > MAX_FILE_BYTES:
            raise DatasetFileError(f"{pkl_path}: {size} bytes, more than the {MAX_FILE_BYTES} a pickle may have here")
        data = f.read()
    return parse_humanact12(data, str(pkl_path))


def convert_humanact12(pkl_path, out_path, fps=20.0, up="auto"):
    """humanact12poses.pkl -> vMDM motion collection .npz. Returns the number of clips."""
    if up not in ("auto", *_UP_ROTATIONS):
        raise ValueError(f"up must be 'auto' or one of {sorted(_UP_ROTATIONS)}, got {up!r}")
    clips = read_humanact12(pkl_path)
    lengths, all_poses, all_trans, labels, sources = [], [], [], [], []
    for i, (p, joints, a) in enumerate(clips):
        F = p.shape[0]
        has_joints = joints is not None
        axis = up
        if axis == "auto":
            if joints is None:
                from . import fk
                joints = fk(p, np.zeros((F, 3)))
            axis = detect_up(joints)
        R = _UP_ROTATIONS[axis]
        trans = joints[:, 0] if has_joints else np.zeros((F, 3))
        all_poses.append(_rotate_root(p, R))
        all_trans.append(trans @ R.T)
        labels.append(json.dumps({"action": HUMANACT12_ACTIONS[a] if 0 <= a < len(HUMANACT12_ACTIONS) else str(a)}))
        sources.append(f"{pkl_path}#{i}")
        lengths.append(F)
    C = len(lengths)
    _write_npz_atomically(out_path,
                          format=np.array("vmdm.motions"),
                          lengths=np.array(lengths, dtype=np.int64),
                          fps=np.full(C, float(fps)),
                          poses=np.concatenate(all_poses).astype(np.float32),
                          trans=np.concatenate(all_trans).astype(np.float32),
                          skeleton=np.array("smpl24"),
                          labels=np.array(labels),
                          sources=np.array(sources))
    return C


def _write_npz_atomically(path, **arrays):
    """np.savez into a unique temporary file beside ``path``, fsync, rename over it: readers never see
    half a file, the previous file stays whole when writing fails (disk full), nothing is left behind."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".tmp-", dir=d)
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise OSError(e.errno, f"cannot write {path}: {e.strerror}") from e
        raise


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python3 -m vmdm.datasets",
                                     description="Dataset converters for vmdm prepare.")
    sub = parser.add_subparsers(dest="command", required=True)
    h = sub.add_parser("humanact12", help="humanact12poses.pkl -> motion collection .npz")
    h.add_argument("--input", required=True, help="humanact12poses.pkl")
    h.add_argument("--out", required=True, help=".npz to write")
    h.add_argument("--fps", type=float, default=20.0, help="frame rate of the clips (default 20)")
    h.add_argument("--up", default="auto", help="up axis of the data: auto (detected), y, -y, z, -z, x, -x")
    args = parser.parse_args(argv)
    try:
        n = convert_humanact12(args.input, args.out, fps=args.fps, up=args.up)
    except (OSError, ValueError) as e:  # DatasetFileError and RestrictedPickleError are ValueErrors
        print(f"vmdm.datasets humanact12: error: {e}", file=sys.stderr)
        return 1
    print(f"vmdm.datasets humanact12: {n} clips -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
