"""Texture descriptors: ROI patches -> feature vectors (SPEC §5: SFTA is the default).

Contract (every ``descriptor`` stage)
-------------------------------------
::

    stage.fit(patches, y)          # trainable stages only; fitted on the training split only
    X = stage.transform(patches)   # (N, h, w) uint8 -> (N, d) float64, finite
    stage.dim                      # d, known before transform is called
    stage.feature_names()          # d strings

Attributes ``trainable`` (bool), ``colour`` (bool: wants (N, h, w, 3) RGB patches) and ``notes``, a
``collections.Counter`` of event names through which a stage reports deliberate departures (e.g. SFTA's
empty border image), which the run records (an empty ``Counter()`` where there is nothing to report).
``transform`` is deterministic, handles N = 0 (returns (0, d)) and raises ``ValueError`` naming the expected
dtype/shape. The members are those of :class:`Descriptor`.

Trainable stages (``trainable = True``, e.g. the CNN of ``plugins/cnn``) meet :class:`TrainableDescriptor`::

    stage.fit(patches, y, groups=None, progress=False)   # groups: frame keys (both ROIs of a frame share
                                                         # one) for an internal validation split
    stage.fitted                   # bool: transform works (after fit or load_state)
    stage.fit_info                 # dict, JSON-ready: what the fit did (epochs, time, ...), recorded by the run
    stage.state_arrays()           # dict[str, ndarray], no object arrays: the fitted state, saved in model.npz
    stage.load_state(arrays)       # restores it into a stage built from the same config; returns the stage
    stage.version                  # str: part of the trained-feature cache key (bump on changes; "" for none)
    stage.fit_transform_training(patches, y, groups=None, progress=False)   # fit, and return the (N, d)
                                   # features the *training* rows get (e.g. out of fold, from models that did
                                   # not see the row; else fit(...).transform(patches)); transform then gives
                                   # every other row's

Registration refuses a stage class that lacks one of these members, naming it
(:func:`tcp.core.plugins.check_stage_class`); tcp then uses them without asking.

tcp fits them on the training split only (:func:`tcp.data.trained.trained_features`), after the split:
until then the samples carry the ROI patches. ``transform`` before fitting raises naming what to call.
"""

from __future__ import annotations

import collections
from typing import Optional, Protocol, cast

import numpy as np


class Descriptor(Protocol):
    """The contract of every ``descriptor`` stage (the module docstring; checked at registration).

    ``notes`` counts deliberate departures per event name (the run records them; tcp clears it after
    reading): a stage with nothing to report keeps an empty ``collections.Counter()``.
    """

    trainable: bool
    colour: bool
    dim: int
    notes: collections.Counter[str]

    def fit(self, patches: np.ndarray, y: np.ndarray) -> "Descriptor": ...

    def transform(self, patches: np.ndarray) -> np.ndarray: ...

    def feature_names(self) -> list[str]: ...


class DescriptorState(Protocol):
    """The fitted state of a trainable descriptor, as a model file keeps it (:meth:`GatedModel.attach_descriptor
    <tcp.model.gated.GatedModel.attach_descriptor>`): the fit report and the state as named plain arrays."""

    fit_info: dict

    def state_arrays(self) -> dict[str, np.ndarray]: ...

    def load_state(self, arrays: dict[str, np.ndarray]) -> "DescriptorState": ...


class TrainableDescriptor(Descriptor, DescriptorState, Protocol):
    """What a descriptor with ``trainable = True`` adds (the module docstring): checked at registration for
    a class that sets ``trainable = True`` (``tcp.core.plugins.KindSpec.capabilities``).

    ``version`` is part of the trained-feature cache key (``""``: no version). ``fit_transform_training``
    returns the features the *training* rows get; a stage with nothing special to do there returns
    ``self.fit(patches, y, groups=groups, progress=progress).transform(patches)``.
    """

    fitted: bool
    version: str

    def fit(
        self, patches: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None, progress: bool = False
    ) -> "TrainableDescriptor": ...

    def fit_transform_training(
        self, patches: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None, progress: bool = False
    ) -> np.ndarray: ...


def as_trainable(descriptor: Descriptor) -> TrainableDescriptor | None:
    """``descriptor`` as a :class:`TrainableDescriptor` where its ``trainable`` says it is one, else None
    (the registry has checked that a trainable stage meets that protocol)."""
    return cast(TrainableDescriptor, descriptor) if descriptor.trainable else None


def check_gray_patches(patches, who: str) -> np.ndarray:
    """Validate a descriptor's input: a ``(N, h, w)`` ``uint8`` array (the contract above).

    Raises ``ValueError`` naming ``who`` (e.g. ``"Sfta.transform"``), what was expected and what was
    received. Every gray-patch descriptor, built in or plugin, uses this check.
    """
    if not isinstance(patches, np.ndarray) or patches.dtype != np.uint8 or patches.ndim != 3:
        got = (
            f"shape {patches.shape} and dtype {patches.dtype}"
            if isinstance(patches, np.ndarray)
            else type(patches).__name__
        )
        raise ValueError(f"{who} expects gray patches of shape (N, h, w) and dtype uint8, got {got}")
    return patches


# ---- built-in stages below ----------------------------------------------------------------------
#
# SFTA (SPEC §5; thesis §3.3.3; Costa, Humpire-Mamani and Traina 2012): the stage and its config; the
# pure functions it applies to each patch are tcp.stages.sfta's (the thresholds tcp.stages.otsu's).

from collections import Counter  # noqa: E402  (the built-in part starts below the contract)
from dataclasses import dataclass  # noqa: E402

from tcp.stages import StageSpec  # noqa: E402
from tcp.stages.otsu import _check_n_thresholds  # noqa: E402
from tcp.stages.sfta import _check_options, _sfta_with_notes, sfta_dim, sfta_feature_names  # noqa: E402


@dataclass
class SftaConfig:
    """SFTA descriptor options (SPEC §5).

    ``thresholds=null`` (default) picks the variant's own method: ``multiotsu`` for ``variant=thesis``,
    ``recursive`` for ``variant=authors`` (the only one the authors' code has), so the single override
    ``descriptor.variant=authors`` reproduces the authors' code.
    """

    _target_: str = "tcp.stages.descriptor.Sfta"
    n_thresholds: int = 8
    variant: str = "thesis"
    thresholds: Optional[str] = None


class Sfta:
    """SFTA descriptor stage: (N, h, w) uint8 gray patches -> (N, d) float64 (SPEC §5).

    Parameters
    ----------
    n_thresholds, variant, thresholds
        See :func:`tcp.stages.sfta.sfta_features`.

    Attributes
    ----------
    notes : collections.Counter
        ``'empty_border'``: binary images whose border image was empty (FD and mean gray set to 0, a
        deliberate departure from the authors' NaN), summed over every patch transformed; the thesis
        variant's repeated last image counts again.
    """

    trainable = False
    colour = False

    def __init__(self, n_thresholds: int = 8, variant: str = "thesis", thresholds: str | None = None):
        if thresholds is None:
            thresholds = "recursive" if variant == "authors" else "multiotsu"
        _check_options(variant, thresholds)
        self.n_thresholds = _check_n_thresholds(n_thresholds)
        self.variant = variant
        self.thresholds = thresholds
        self.dim = sfta_dim(self.n_thresholds, variant)
        self.notes: Counter[str] = Counter()

    def fit(self, patches, y=None):
        """No-op (SFTA has nothing to learn); returns self."""
        return self

    def transform(self, patches):
        """SFTA vector of each patch.

        Parameters
        ----------
        patches : (N, h, w) uint8 ndarray

        Returns
        -------
        X : (N, d) float64 ndarray
        """
        check_gray_patches(patches, "Sfta.transform")
        out = np.empty((patches.shape[0], self.dim), dtype=np.float64)
        if patches.shape[0] == 0:
            return out
        if patches.shape[1] < 1 or patches.shape[2] < 1:
            raise ValueError(f"Sfta.transform expects non-empty patches, got shape {patches.shape}")
        empty = 0
        for i, patch in enumerate(patches):
            out[i], n_empty = _sfta_with_notes(
                np.ascontiguousarray(patch), self.n_thresholds, self.variant, self.thresholds
            )
            empty += n_empty
        if empty:
            self.notes["empty_border"] += empty
        return out

    def feature_names(self):
        return sfta_feature_names(self.n_thresholds, self.variant)

    def __repr__(self):
        return f"Sfta(n_thresholds={self.n_thresholds}, variant={self.variant!r}, thresholds={self.thresholds!r})"


def stage_specs():
    return [
        StageSpec(
            "descriptor",
            "sfta",
            SftaConfig,
            "Segmentation-based fractal texture analysis (Costa et al. 2012), thesis variant by default",
        )
    ]
