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
import pickletools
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


def _is_int(x):
    return type(x) is int


def _short(x, n=80):
    try:
        s = str(x)
    except Exception:  # a str() of a strange object must not hide the real error
        s = type(x).__name__
    return s if len(s) <= n else s[:n] + "..."


def _global_refused(name, module, attr):
    return RestrictedPickleError(f"{name}: refusing to load global '{_short(module)}.{_short(attr)}': this file may only "
                                 "hold numpy arrays and plain builtin values (restricted unpickler)")


# --- the opcode stream, checked before anything is unpickled ------------------------------------
# pickle.Unpickler (C) runs the opcodes; it cannot be told to refuse some of them, to bound the
# nesting (CPython hashes nested tuples recursively in C: a deep tuple used as a dict key kills the
# process) or to say on what BUILD/APPEND/SETITEM may act. So the stream is first walked with
# pickletools.genops, the documented opcode reader, over a model of the unpickler's stack and memo:
# what each value is (its kind), how deeply it nests and which global a call result came from.

_REFUSED_OPCODES = {
    "NEWOBJ": "NEWOBJ (class instances)", "NEWOBJ_EX": "NEWOBJ_EX (class instances)", "OBJ": "OBJ (class instances)",
    "INST": "INST (class instances)", "PERSID": "persistent references", "BINPERSID": "persistent references",
    "EXT1": "copyreg extension codes", "EXT2": "copyreg extension codes", "EXT4": "copyreg extension codes",
    "NEXT_BUFFER": "out-of-band buffers", "READONLY_BUFFER": "out-of-band buffers",
}
_STRING_OPCODES = {"STRING", "BINSTRING", "SHORT_BINSTRING", "UNICODE", "SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8"}
_BUILDABLE = {"_g_reconstruct", "_g_dtype"}  # the calls whose result numpy's pickles BUILD (__setstate__)
_CALL_KINDS = {"_g_list": "list", "_g_dict": "dict", "_g_ordered_dict": "dict", "_g_set": "set", "_g_tuple": "tuple",
               "_g_frozenset": "frozenset", "_g_bytearray": "bytearray"}


class _Value:
    """What the stream model knows of one stack value."""

    __slots__ = ("kind", "depth", "text", "call", "built")

    def __init__(self, kind, depth=0, text=None, call=None):
        self.kind, self.depth, self.text, self.call, self.built = kind, depth, text, call, False


class _StreamCheck:
    def __init__(self, data, name):
        self.data, self.name = data, name
        self.stack, self.marks, self.memo, self.hashed, self.ops = [], [], {}, 0, 0

    def err(self, msg):
        return RestrictedPickleError(f"{self.name}: {msg}")

    def made(self, kind, depth, **kw):
        if depth > MAX_DEPTH:
            raise self.err(f"containers nested deeper than {MAX_DEPTH} levels")
        return _Value(kind, depth, **kw)

    def grow(self, container, items):
        depth = max(container.depth, 1 + max((v.depth for v in items), default=0))
        if depth > MAX_DEPTH:
            raise self.err(f"containers nested deeper than {MAX_DEPTH} levels")
        container.depth = depth

    def count(self, n):
        self.hashed += n
        if self.hashed > MAX_HASHED_ITEMS:
            raise self.err(f"more than {MAX_HASHED_ITEMS} dict/set entries")

    def pop(self, n=1):
        fence = self.marks[-1] if self.marks else 0
        if len(self.stack) - n < fence:
            raise self.err("unpickling stack underflow (malformed pickle)")
        items = self.stack[len(self.stack) - n:]
        del self.stack[len(self.stack) - n:]
        return items

    def pop_mark(self):
        if not self.marks:
            raise self.err("MARK not found (malformed pickle)")
        at = self.marks.pop()
        items = self.stack[at:]
        del self.stack[at:]
        return items

    def top(self, op, kinds):
        if len(self.stack) <= (self.marks[-1] if self.marks else 0):
            raise self.err("unpickling stack underflow (malformed pickle)")
        v = self.stack[-1]
        if v.kind not in kinds:
            raise self.err(f"{op} on a {v.kind} (only {'/'.join(kinds)})")
        return v

    def run(self):
        try:
            for self.ops, (op, arg, _) in enumerate(pickletools.genops(self.data), 1):
                if self.ops > MAX_OPCODES:
                    raise self.err(f"more than {MAX_OPCODES} opcodes")
                self.step(op, arg)
        except (ValueError, KeyError) as e:  # genops: an unknown opcode, a truncated argument
            if isinstance(e, RestrictedPickleError):
                raise
            raise self.err(f"not a valid pickle of numpy arrays and builtin values ({_short(e, 200)})") from e

    def step(self, op, arg):
        name, push = op.name, self.stack.append
        if name in _REFUSED_OPCODES:
            raise self.err(f"refusing {_REFUSED_OPCODES[name]} in a restricted pickle")
        if name in ("PROTO", "FRAME"):
            return
        if name == "STOP":
            self.pop()
        elif name in _STRING_OPCODES:
            push(_Value("str", text=arg if isinstance(arg, str) else None))
        elif name in ("EMPTY_LIST", "EMPTY_DICT", "EMPTY_SET", "EMPTY_TUPLE"):
            push(self.made(op.stack_after[0].name, 1))
        elif name == "MARK":
            self.marks.append(len(self.stack))
        elif not op.stack_before and len(op.stack_after) == 1 and name not in ("GET", "BINGET", "LONG_BINGET", "GLOBAL"):
            push(_Value(op.stack_after[0].name))  # numbers, bytes, None, booleans
        elif name == "POP":
            if self.marks and self.marks[-1] == len(self.stack):
                self.marks.pop()
            else:
                self.pop()
        elif name == "POP_MARK":
            self.pop_mark()
        elif name == "DUP":
            push(self.pop()[0])
            push(self.stack[-1])
        elif name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
            if not self.stack:
                raise self.err("memo of an empty stack (malformed pickle)")
            index = len(self.memo) if name == "MEMOIZE" else arg
            # picklers number memo entries 0, 1, 2, ...; pickle.Unpickler keeps an array up to the
            # largest index, so one huge index would allocate gigabytes
            if not 0 <= index < self.ops:
                raise self.err(f"memo index {_short(index)} at opcode {self.ops} (picklers number them in order)")
            self.memo[index] = self.stack[-1]
        elif name in ("GET", "BINGET", "LONG_BINGET"):
            if arg not in self.memo:
                raise self.err(f"memo entry {arg} was never stored (malformed pickle)")
            push(self.memo[arg])
        elif name in ("TUPLE", "LIST", "DICT", "FROZENSET"):
            items = self.pop_mark()
            if name == "DICT":
                if len(items) % 2:
                    raise self.err("DICT with an odd number of items")
                self.count(len(items) // 2)
            elif name == "FROZENSET":
                self.count(len(items))
            push(self.made(op.stack_after[0].name, 1 + max((v.depth for v in items), default=0)))
        elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
            items = self.pop(int(name[-1]))
            push(self.made("tuple", 1 + max(v.depth for v in items)))
        elif name == "APPEND":
            value, = self.pop()
            self.grow(self.top("APPEND", ("list",)), (value,))
        elif name == "APPENDS":
            items = self.pop_mark()
            self.grow(self.top("APPENDS", ("list",)), items)
        elif name == "SETITEM":
            pair = self.pop(2)
            self.count(1)
            self.grow(self.top("SETITEM", ("dict",)), pair)
        elif name == "SETITEMS":
            items = self.pop_mark()
            if len(items) % 2:
                raise self.err("SETITEMS with an odd number of items")
            self.count(len(items) // 2)
            self.grow(self.top("SETITEMS", ("dict",)), items)
        elif name == "ADDITEMS":
            items = self.pop_mark()
            self.count(len(items))
            self.grow(self.top("ADDITEMS", ("set",)), items)
        elif name in ("GLOBAL", "STACK_GLOBAL"):
            if name == "GLOBAL":
                module, _, attr = str(arg).partition(" ")
            else:
                module, attr = (v.text for v in self.pop(2))
                if module is None or attr is None:
                    raise self.err("STACK_GLOBAL of names that are not plain strings")
            fn = _GLOBALS.get((module, attr))
            if fn is None:
                raise _global_refused(self.name, module, attr)
            push(_Value("global", call=fn))
        elif name == "REDUCE":
            func, args = self.pop(2)
            if func.kind != "global" or func.call == "ndarray":
                raise self.err(f"REDUCE may only call the allowed constructors, not "
                               f"{'numpy.ndarray' if func.call == 'ndarray' else 'a ' + func.kind}")
            if args.kind != "tuple":
                raise self.err(f"REDUCE arguments must be a tuple, got {args.kind}")
            push(self.made(_CALL_KINDS.get(func.call, "call"), max(1, args.depth), call=func.call))
        elif name == "BUILD":
            state, = self.pop()
            inst = self.stack[-1] if len(self.stack) > (self.marks[-1] if self.marks else 0) else None
            if inst is None or inst.call not in _BUILDABLE or inst.built:
                raise self.err(f"BUILD (__setstate__) on a {inst.kind if inst else 'missing object'}: only the arrays and "
                               "dtypes this pickle makes may be built, once each")
            inst.built = True
            self.grow(inst, (state,))
        else:  # an opcode of a later protocol than this check knows
            raise self.err(f"refusing opcode {name} in a restricted pickle")


# --- the unpickler: pickle.Unpickler with an allow-list in find_class --------------------------

class _Global:
    """What find_class hands out: one of the unpickler's checked constructors, never a real global.
    Immutable, so a BUILD cannot swap the function."""

    __slots__ = ("name", "fn")

    def __init__(self, name, fn):
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "fn", fn)

    def __setattr__(self, key, value):
        raise RestrictedPickleError(f"a restricted pickle may not change {self.name}")

    def __call__(self, *args):
        return self.fn(*args)

    def __repr__(self):
        return f"<restricted {self.name}>"


class _NdarrayToken(_Global):
    """Stands for numpy.ndarray, which the pickle may name (for _reconstruct) but not call."""

    def __call__(self, *args):
        raise self.fn(f"REDUCE may only call the allowed constructors, not {self.name}")


class _Pending:
    """A numpy value this load makes (array, dtype, scalar), held until the load ends: numpy's own
    __setstate__ runs on it only through the checks of RestrictedUnpickler._build_* (numpy 1.24's
    crashes the process on an object array whose list is shorter than its shape, or on an object
    dtype whose flags were cleared), or not at all (_refuse_build). The value replaces it in the
    result."""

    __slots__ = ("value", "build", "err", "built")

    def __init__(self, value, build, err):
        self.value, self.build, self.err, self.built = value, build, err, False

    def __setstate__(self, state):
        if self.built:  # the stream check refuses this first
            raise self.err("BUILD (__setstate__) twice on one array or dtype")
        self.built = True
        self.build(self.value, state)


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that cannot run code chosen by the file, on the documented hooks of
    :class:`pickle.Unpickler`:

    * the stream is checked first (``_StreamCheck``, over :func:`pickletools.genops`): NEWOBJ/OBJ/INST,
      persistent ids, the copyreg extension registry and out-of-band buffers are refused;
      APPEND/SETITEM/ADDITEMS only work on lists/dicts/sets, REDUCE only calls allowed globals with a
      tuple, BUILD only acts on the arrays and dtypes the pickle makes, once each; nesting depth,
      dict/set entries and opcodes are limited;
    * ``find_class`` never imports anything: the few names numpy's and Python's pickles of arrays
      and plain values use (``numpy.core.multiarray._reconstruct``/``scalar``,
      ``numpy.core.numeric._frombuffer``, ``numpy.dtype``, ``_codecs.encode``, builtin
      containers and numbers, ``collections.OrderedDict``) map to checked constructors here;
      every other global (``os.system``, ``builtins.eval``, ``numpy.load``, ``copyreg``,
      ``functools.partial``, ...) raises :class:`RestrictedPickleError`; ``numpy.ndarray`` may only
      be handed to ``_reconstruct``;
    * numpy's ``__setstate__`` runs with its state checked first: plain dtypes (no records,
      sub-arrays or metadata) whose size, alignment and flags the state may not change; arrays
      whose data is exactly as long as the shape says.

    Errors are :class:`RestrictedPickleError` naming the file (``name``).
    """

    def __init__(self, data, name="<pickle>"):
        super().__init__(io.BytesIO(data), encoding="latin1")
        self._data = data
        self._name = name
        self._size = len(data)
        self._hashed = 0

    def _err(self, msg):
        return RestrictedPickleError(f"{self._name}: {msg}")

    def _count(self, n):  # dict/set entries made by calls (dict(pairs), set(items)); the stream check counts the rest
        self._hashed += n
        if self._hashed > MAX_HASHED_ITEMS:
            raise self._err(f"more than {MAX_HASHED_ITEMS} dict/set entries")

    def load(self):
        _StreamCheck(self._data, self._name).run()
        return self._finish(super().load(), {})

    def find_class(self, module, name):
        fn = _GLOBALS.get((module, name))
        if fn is None:
            raise _global_refused(self._name, module, name)
        if fn == "ndarray":
            return _NdarrayToken(f"{module}.{name}", self._err)
        return _Global(f"{module}.{name}", getattr(self, fn))

    def persistent_load(self, pid):
        raise self._err("refusing persistent references in a restricted pickle")

    def _finish(self, obj, done):
        """``obj`` with every _Pending replaced by its array or dtype (containers rebuilt; shared and
        cyclic references kept). Depth is bounded by the stream check."""
        key = id(obj)
        if key in done:
            return done[key]
        t = type(obj)
        if t is _Pending:
            done[key] = obj.value
            if type(obj.value) is np.ndarray and obj.value.dtype.hasobject:
                self._finish(obj.value, done)
            return obj.value
        if t is list:
            done[key] = obj
            obj[:] = [self._finish(x, done) for x in obj]
        elif t in (dict, OrderedDict):
            done[key] = obj
            items = [(self._finish(k, done), self._finish(v, done)) for k, v in obj.items()]
            obj.clear()
            obj.update(items)
        elif t in (tuple, set, frozenset):
            done[key] = obj  # a cycle back into it (through a list) sees the unfinished one
            done[key] = t(self._finish(x, done) for x in obj)
        elif t is np.ndarray and obj.dtype.hasobject:
            done[key] = obj
            flat = obj.reshape(-1)
            for i in range(flat.size):
                flat[i] = self._finish(flat[i], done)
        else:
            done[key] = obj
        return done[key]

    # -- numpy's __setstate__, behind checks --------------------------------------------------
    def _dtype_of(self, d, what):
        if type(d) is not _Pending or not isinstance(d.value, np.dtype):
            raise self._err(f"{what}: expected a numpy.dtype made by this pickle, got {_short(type(d).__name__)}")
        return d.value

    def _shape(self, shape, what):
        if type(shape) is not tuple or len(shape) > _MAX_DIMS or not all(_is_int(s) and s >= 0 for s in shape):
            raise self._err(f"{what}: a shape must be a tuple of at most {_MAX_DIMS} non-negative ints, got {_short(shape)}")
        n = 1
        for s in shape:
            n *= s
        return n

    def _refuse_build(self, value, state):
        # numpy's scalars and arrays have a __setstate__ of their own; only _reconstruct's may be built
        raise self._err(f"BUILD (__setstate__) on a {type(value).__name__} made by a call: only the arrays and dtypes "
                        "of _reconstruct and numpy.dtype may be built")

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
        dtype = self._dtype_of(dtype, "numpy.ndarray")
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
            raw = bytes(raw)
        a.__setstate__((1, shape, dtype, bool(fortran), raw))

    # -- the allowed globals ----------------------------------------------------------------
    def _g_reconstruct(self, subtype, shape, code):
        if type(subtype) is not _NdarrayToken:
            raise self._err(f"_reconstruct may only make numpy.ndarray, not {_short(subtype)}")
        if self._shape(shape, "_reconstruct") != 0 or type(code) not in (bytes, str) or len(code) > 8:
            raise self._err("_reconstruct: expected an empty placeholder array (numpy writes shape (0,), b'b')")
        return _Pending(np.ndarray((0,), np.int8), self._build_array, self._err)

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
        return _Pending(d, self._build_dtype, self._err)

    def _g_scalar(self, dtype, data=None):
        dtype = self._dtype_of(dtype, "numpy scalar")
        if type(data) is str:
            data = data.encode("latin1")
        if dtype.hasobject or type(data) is not bytes or len(data) != dtype.itemsize:
            raise self._err(f"numpy scalar of {dtype.str} needs {dtype.itemsize} bytes")
        return _Pending(_np_multiarray.scalar(dtype, data), self._refuse_build, self._err)

    def _g_frombuffer(self, buf, dtype, shape, order="C"):
        dtype = self._dtype_of(dtype, "_frombuffer")
        n = self._shape(shape, "_frombuffer")
        if dtype.hasobject or type(buf) not in (bytes, bytearray) or len(buf) != n * dtype.itemsize or order not in ("C", "F"):
            raise self._err(f"_frombuffer: {n} elements of {dtype.str} need {n * dtype.itemsize} bytes in order C or F")
        return _Pending(np.frombuffer(buf, dtype=dtype).reshape(shape, order=order), self._refuse_build, self._err)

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
