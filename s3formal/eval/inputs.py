"""Batched inputs for evaluation: the observation batch and the layout of objects, as tensors.

A batch holds ``B`` states. Every object value may carry the batch dimension or not (a layout shared by
the whole batch). Sets of objects are padded to a common size with a boolean mask, so that sets whose size
varies from state to state (``vecK[*]``) are evaluated without Python loops; masked-out slots are zeroed,
so that whatever was in them (even NaN) is never read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from s3formal.errors import InputError
from s3formal.lang.resolve import Spec


@dataclass(frozen=True)
class SetValue:
    """A set of objects for a batch: ``values`` (B or 1, N, K) — or (B or 1, N) for ``real`` sets — and
    ``mask`` (B or 1, N), true where a slot holds an object."""

    values: torch.Tensor
    mask: torch.Tensor
    full: bool = False
    """True when every slot holds an object (the mask is all true), so masking can be skipped."""
    empty: bool = False
    """True when no slot holds an object, in any state: a quantifier over the set is its neutral value
    (``forall``: true, margin +inf; ``exists``: false, -inf) without evaluating its body."""


@dataclass(frozen=True)
class Batch:
    """Normalised inputs: ``obs`` is (B, D); objects are (B or 1[, K]); sets are :class:`SetValue`."""

    obs: torch.Tensor
    objects: Mapping[str, torch.Tensor]
    sets: Mapping[str, SetValue]

    @property
    def size(self) -> int:
        return int(self.obs.shape[0])


def pad_sets(items: Sequence[Any], dim: int, dtype: torch.dtype = torch.float64) -> SetValue:
    """Pad a list of per-state sets (each an (n_i, K) array, or (n_i,) for ``real`` sets) to one tensor."""
    arrays = [np.asarray(x, dtype=np.float64).reshape((-1, dim) if dim else (-1,)) for x in items]
    n = max((a.shape[0] for a in arrays), default=0)
    shape = (len(arrays), n, dim) if dim else (len(arrays), n)
    values = np.zeros(shape)
    mask = np.zeros((len(arrays), n), dtype=bool)
    for i, a in enumerate(arrays):
        values[i, : a.shape[0]] = a
        mask[i, : a.shape[0]] = True
    return SetValue(
        torch.as_tensor(values, dtype=dtype), torch.as_tensor(mask), bool(mask.all()), not bool(mask.any())
    )


def _tensor(x: Any, dtype: torch.dtype, what: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(dtype) if x.dtype != dtype else x
    try:
        return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=dtype)
    except (TypeError, ValueError) as err:
        raise InputError(f"{what}: not an array of numbers ({err})") from None


def make_batch(
    spec: Spec,
    obs: Any,
    objects: Mapping[str, Any] | None = None,
    dtype: torch.dtype = torch.float64,
) -> Batch:
    """Check shapes against ``spec`` and build a :class:`Batch`.

    ``obs`` is (B, D) or (D,) with D >= the highest index the spec reads. ``objects`` maps each declared
    object to (B, K), (K,), (B,) or a scalar, and each declared set to (B, N, K), (N, K), a
    :class:`SetValue`, or (N,)/(B, N) for ``real`` sets. Undeclared names are ignored.
    """
    objects = objects or {}
    o = _tensor(obs, dtype, "obs")
    if o.ndim == 1:
        o = o.unsqueeze(0)
    if o.ndim != 2:
        raise InputError(f"obs must be (B, D) or (D,), got shape {tuple(o.shape)}")
    if o.shape[1] < spec.obs_size:
        raise InputError(f"obs has {o.shape[1]} components but the spec reads obs[{spec.obs_size - 1}]")
    b = o.shape[0]
    singles: dict[str, torch.Tensor] = {}
    for ov in spec.objects:
        if ov.name not in objects:
            raise InputError(f"object '{ov.name}' is missing")
        t = _tensor(objects[ov.name], dtype, f"object '{ov.name}'")
        k = ov.type.dim
        want = (k,) if k else ()
        if tuple(t.shape) == want:
            t = t.unsqueeze(0)
        elif not (t.ndim == len(want) + 1 and tuple(t.shape[1:]) == want and t.shape[0] in (1, b)):
            raise InputError(f"object '{ov.name}' : {ov.type} has the wrong shape {tuple(t.shape)}")
        singles[ov.name] = t
    sets: dict[str, SetValue] = {}
    for s in spec.sets:
        if s.name not in objects:
            raise InputError(f"object set '{s.name}' is missing")
        sets[s.name] = _set_value(s.name, s.type.dim, s.count, objects[s.name], b, dtype)
    return Batch(o, singles, sets)


def _set_value(name: str, k: int, count: int | None, raw: Any, b: int, dtype: torch.dtype) -> SetValue:
    if isinstance(raw, SetValue):
        values, mask = _tensor(raw.values, dtype, f"set '{name}'"), raw.mask.to(torch.bool)
    else:
        values = _tensor(raw, dtype, f"set '{name}'")
        elem = 1 if k else 0
        if values.ndim == elem + 1:
            values = values.unsqueeze(0)
        if values.ndim == elem and values.numel() == 0:
            values = values.reshape((1, 0, k) if k else (1, 0))
        mask = torch.ones(values.shape[:2], dtype=torch.bool)
    elem_shape = (k,) if k else ()
    ok = values.ndim == 2 + len(elem_shape) and tuple(values.shape[2:]) == elem_shape
    ok = ok and values.shape[0] in (1, b) and tuple(mask.shape) == tuple(values.shape[:2])
    if not ok:
        kind = f"vec{k}" if k else "real"
        raise InputError(f"object set '{name}' of {kind} has the wrong shape {tuple(values.shape)}")
    if count is not None:
        sizes = mask.sum(dim=1)
        if bool((sizes != count).any()):
            raise InputError(f"object set '{name}' must have exactly {count} elements")
    if values.shape[1] == 0:  # an empty set: one masked-out slot keeps every reduction well defined
        values = torch.zeros(values.shape[0], 1, *elem_shape, dtype=dtype)
        mask = torch.zeros(values.shape[0], 1, dtype=torch.bool)
        return SetValue(values, mask, False, empty=True)
    full = bool(mask.all())
    if not full:
        m = mask.reshape(mask.shape + (1,) * len(elem_shape))
        values = torch.where(m, values, torch.zeros((), dtype=dtype))
    return SetValue(values, mask, full, empty=not bool(mask.any()))


def take_layouts(objects: Mapping[str, Any], rows: torch.Tensor | slice, repeat: int = 1) -> dict[str, Any]:
    """Rows ``rows`` (indices, or a slice: views) of a batch of layouts, the objects' tensors and the
    :class:`SetValue` sets with a batch dimension, each row repeated ``repeat`` times in place (row ``i``
    becomes ``repeat`` consecutive rows). A subset keeps the set's ``full`` and ``empty`` flags: a subset of
    full rows is full, of rows without elements has none."""
    out: dict[str, Any] = {}
    for k, v in objects.items():
        if isinstance(v, SetValue):
            vals, mask = v.values[rows], v.mask[rows]
            if repeat != 1:
                vals, mask = vals.repeat_interleave(repeat, 0), mask.repeat_interleave(repeat, 0)
            out[k] = SetValue(vals, mask, v.full, v.empty)
        else:
            out[k] = v[rows] if repeat == 1 else v[rows].repeat_interleave(repeat, 0)
    return out


def take_batch(b: Batch, rows: torch.Tensor | slice, obs: torch.Tensor) -> Batch:
    """The already checked layouts of ``rows`` of ``b`` (a layout shared by the batch, with one row, is
    kept as it is) with the observations ``obs``: no re-validation."""
    objects = {k: v if v.shape[0] == 1 else v[rows] for k, v in b.objects.items()}
    sets = {
        k: v if v.values.shape[0] == 1 else SetValue(v.values[rows], v.mask[rows], v.full, v.empty)
        for k, v in b.sets.items()
    }
    return Batch(obs, objects, sets)
