"""A small CNN trained from scratch on the ROI patches: a *trainable* ``descriptor`` stage for tcp.

The network regresses the (log) vibration target from a patch; its penultimate layer, a ``dim``-wide
``tanh`` embedding, is the feature vector the TNUD-gated exact GPs consume ("CNN features for the GP"),
so the predictive uncertainty still comes from the GP. The descriptor contract is the docstring of
:mod:`tcp.stages.descriptor`; a trainable stage is fitted by tcp on the training split only, its outputs
are cached keyed by the split, and its weights travel in ``model.npz`` (:meth:`Cnn.state_arrays`,
:meth:`Cnn.load_state`).

Layout, as in tcp's own stages: pure functions first (arrays in, arrays out), the network, the training
loop, then the config dataclass, the stage class Hydra builds from it, and ``stage_specs`` (the entry
point). Plain ``torch.nn`` only: no torchvision, no pretrained weights, nothing fetched at run time.

Network (defaults): area-average downsampling by 4 (250 x 100 -> 62 x 25), three blocks of
``conv 3x3 -> batch norm -> ReLU -> max pool 2`` (16, 32, 64 channels), global average *and* max pooling
(128 values: "how much texture" and "the strongest local feature", e.g. a stone), ``Linear(128, dim) ->
tanh`` (the embedding, 8 wide) and a linear head (the standardised target; a second output, the log variance, for
``loss=gaussian_nll``).

Cross-fitting (``cross_fit=k``, k >= 2): the training frames are dealt into k folds (:func:`cross_fit_folds`)
and k networks are trained, each without one fold. The feature is then the networks' scalar output (the
prediction of the target, standardised on all training rows: ``dim`` = 1, name ``cnn_pred``), not the
embedding (the embeddings of separately trained networks are not aligned, so they cannot be mixed or
averaged). A training row gets the output of the network that did not see it (:meth:`Cnn.fit_transform_training`,
out of fold); any other row (test rows, ``tcp predict``) the mean of the k networks' outputs
(:meth:`Cnn.transform`). So the GP sees training and test rows through the same kind of mapping, a
prediction from networks that never saw the row, and its noise is not fitted to in-sample residuals.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from tcp.core.errors import ConfigError
from tcp.core.limits import MAX_CNN_BLOCKS, MAX_CNN_NETWORKS, MAX_CNN_WIDTH, refuse_over
from tcp.stages import StageSpec
from tcp.stages.descriptor import check_gray_patches

TARGETS = ("auto", "log", "linear")
LOSSES = ("mse", "gaussian_nll")
DEFAULT_CHANNELS = (16, 32, 64)
MIN_VALIDATION_GROUPS = 10  # below this many frames in the fit, no early stopping: train max_epochs
STATE_FORMAT = "tcp_cnn/1"
CROSS_FIT_STATE_FORMAT = "tcp_cnn/cross_fit/1"  # k networks: member<j>/<a single network's state>, shared target scale


class NotFittedError(RuntimeError):
    """The CNN descriptor was asked to transform before it was fitted (or its state loaded)."""


# ---- pure functions -----------------------------------------------------------------------------


def check_colour_patches(patches, who: str) -> np.ndarray:
    """Validate RGB input: a ``(N, h, w, 3)`` ``uint8`` array; ``ValueError`` naming what was received."""
    if not isinstance(patches, np.ndarray) or patches.dtype != np.uint8 or patches.ndim != 4 or patches.shape[3] != 3:
        got = (
            f"shape {patches.shape} and dtype {patches.dtype}"
            if isinstance(patches, np.ndarray)
            else type(patches).__name__
        )
        raise ValueError(f"{who} expects RGB patches of shape (N, h, w, 3) and dtype uint8, got {got}")
    return patches


def downsample_patches(patches, factor: int) -> np.ndarray:
    """Area-average ``uint8`` patches by an integer factor into a float32 network input.

    Parameters
    ----------
    patches : (N, h, w) or (N, h, w, 3) uint8 ndarray
    factor : int
        >= 1. Rows and columns beyond a multiple of ``factor`` are dropped (bottom and right).

    Returns
    -------
    x : (N, C, h // factor, w // factor) float32 ndarray
        Values in [0, 1] (gray values / 255), ``C`` = 1 (gray) or 3 (RGB).

    Examples
    --------
    >>> p = np.array([[[0, 255], [255, 0]]], np.uint8)
    >>> downsample_patches(p, 2)
    array([[[[0.5]]]], dtype=float32)
    """
    a = np.asarray(patches)
    if a.ndim == 3:
        a = a[..., None]
    n, h, w, c = a.shape
    f = int(factor)
    hh, ww = h // f, w // f
    a = a[:, : hh * f, : ww * f].astype(np.float32)
    a = a.reshape(n, hh, f, ww, f, c).mean(axis=(2, 4)) / np.float32(255.0)
    return np.ascontiguousarray(a.transpose(0, 3, 1, 2))


def validation_mask(n: int, groups=None, fraction: float = 0.15, seed: int = 0) -> np.ndarray:
    """Held-out rows of the fit for early stopping: a seeded random ``fraction`` of the *groups*.

    Both ROIs of a frame share a group (and a target), so they fall on the same side; without groups every
    row is its own group. Fewer than ``MIN_VALIDATION_GROUPS`` groups, or ``fraction == 0``, hold out
    nothing.

    Returns
    -------
    (n,) bool ndarray
        True for the validation rows.
    """
    keys = np.arange(n) if groups is None else np.asarray(groups).astype(str)
    if keys.shape != (n,):
        raise ValueError(f"groups must have shape ({n},) to match the patches, got shape {keys.shape}")
    uniq, inv = np.unique(keys, return_inverse=True)
    n_val = int(round(fraction * uniq.size))
    if fraction <= 0 or uniq.size < MIN_VALIDATION_GROUPS or n_val < 1:
        return np.zeros(n, bool)
    held = np.zeros(uniq.size, bool)
    held[np.random.default_rng(seed).permutation(uniq.size)[:n_val]] = True
    return held[inv]


def cross_fit_folds(n: int, k: int, groups=None, seed: int = 0) -> np.ndarray:
    """Deal the rows of a fit into ``k`` cross-fitting folds by group (frame): a group never spans two folds.

    The distinct groups are put in a seeded random order and dealt round-robin, so the folds' group counts
    differ by at most one.

    Parameters
    ----------
    n : int
        Rows.
    k : int
        Folds, >= 2.
    groups : (n,) array_like, optional
        Frame keys (both ROIs of a frame share one); None: every row its own group.
    seed : int

    Returns
    -------
    (n,) int64 ndarray
        The fold (0 .. k - 1) of each row.

    Raises
    ------
    ValueError
        Fewer than ``k`` groups, or ``groups`` of the wrong shape.
    """
    keys = np.arange(n) if groups is None else np.asarray(groups).astype(str)
    if keys.shape != (n,):
        raise ValueError(f"groups must have shape ({n},) to match the patches, got shape {keys.shape}")
    uniq, inv = np.unique(keys, return_inverse=True)
    if uniq.size < k:
        raise ValueError(f"descriptor.cross_fit={k} needs at least {k} frames (groups) in the fit, got {uniq.size}")
    fold_of_group = np.empty(uniq.size, dtype=np.int64)
    fold_of_group[np.random.default_rng(seed).permutation(uniq.size)] = np.arange(uniq.size) % k
    return fold_of_group[inv]


# ---- the network --------------------------------------------------------------------------------


class CnnNet(nn.Module):
    """conv blocks -> global avg+max pooling -> ``Linear -> tanh`` embedding -> linear head.

    ``forward(x)`` returns ``(embedding (N, dim), output (N, n_out))``.
    """

    def __init__(self, in_channels: int, channels, dim: int, n_out: int):
        super().__init__()
        layers, c = [], in_channels
        for co in channels:
            layers += [
                nn.Conv2d(c, co, 3, padding=1, bias=False),
                nn.BatchNorm2d(co),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(2),
            ]
            c = co
        self.trunk = nn.Sequential(*layers)
        self.embed = nn.Linear(2 * c, dim)
        self.head = nn.Linear(dim, n_out)

    def forward(self, x):
        h = self.trunk(x)
        pooled = torch.cat([h.mean(dim=(2, 3)), h.amax(dim=(2, 3))], dim=1)
        e = torch.tanh(self.embed(pooled))
        return e, self.head(e)


@contextlib.contextmanager
def torch_settings(threads: int, deterministic: bool = True):
    """Intra-op threads and deterministic algorithms for the block, restored afterwards."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    n = int(threads) if threads and threads > 0 else max(1, len(os.sched_getaffinity(0)))
    torch.set_num_threads(n)
    if deterministic:
        torch.use_deterministic_algorithms(True)
    try:
        yield n
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def _loss(out, t, kind):
    if kind == "mse":
        return torch.mean((out[:, 0] - t) ** 2)
    var = nn.functional.softplus(out[:, 1]) + 1e-3
    return torch.mean(0.5 * (torch.log(var) + (out[:, 0] - t) ** 2 / var))


def _evaluate(net, x, t, kind, batch=512):
    net.eval()
    with torch.no_grad():
        total = 0.0
        for b in range(0, x.shape[0], batch):
            total += float(_loss(net(x[b : b + batch])[1], t[b : b + batch], kind)) * min(batch, x.shape[0] - b)
    return total / x.shape[0]


def _augment(xb, gen):
    """Random left-right and up-down flips (a wheel track's texture has no preferred direction)."""
    n = xb.shape[0]
    flip_w = (torch.rand(n, generator=gen) < 0.5)[:, None, None, None]
    flip_h = (torch.rand(n, generator=gen) < 0.5)[:, None, None, None]
    xb = torch.where(flip_w, xb.flip(-1), xb)
    return torch.where(flip_h, xb.flip(-2), xb)


def train_network(
    net, x, t, val, *, loss, max_epochs, patience, batch_size, lr, weight_decay, augment, seed, progress=False
):
    """Fit ``net`` to standardised targets ``t`` with AdamW, early-stopped on the ``val`` rows.

    The weights of the epoch with the lowest validation loss are restored (the last epoch's without
    validation rows). Returns a dict of what happened (epochs, best epoch, losses per epoch).
    """
    from tqdm import tqdm

    gen = torch.Generator().manual_seed(int(seed))
    fit_idx = torch.from_numpy(np.flatnonzero(~val))
    x_fit, t_fit = x[fit_idx], t[fit_idx]
    x_val, t_val = x[torch.from_numpy(np.flatnonzero(val))], t[torch.from_numpy(np.flatnonzero(val))]
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, max_epochs))
    n = x_fit.shape[0]
    best = (math.inf, -1, None)
    history = {"train_loss": [], "val_loss": []}
    bar = tqdm(range(max_epochs), desc="cnn descriptor", unit="epoch", disable=not progress, leave=False)
    for epoch in bar:
        net.train()
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for b in range(0, n, batch_size):
            idx = perm[b : b + batch_size]
            if idx.numel() < 2 and n >= 2:  # batch norm needs two samples; the tail joins the next epoch
                continue
            xb = x_fit[idx]
            if augment:
                xb = _augment(xb, gen)
            opt.zero_grad(set_to_none=True)
            lv = _loss(net(xb)[1], t_fit[idx], loss)
            lv.backward()
            opt.step()
            total += float(lv.detach()) * idx.numel()
        sched.step()
        history["train_loss"].append(total / max(n, 1))
        if x_val.shape[0]:
            v = _evaluate(net, x_val, t_val, loss)
            history["val_loss"].append(v)
            bar.set_postfix(val=f"{v:.4f}")
            if v < best[0]:
                best = (v, epoch, copy.deepcopy(net.state_dict()))
            elif epoch - best[1] >= patience:
                break
    if best[2] is not None:
        net.load_state_dict(best[2])
    epochs = len(history["train_loss"])
    return {
        "epochs": epochs,
        "best_epoch": (best[1] + 1) if best[2] is not None else epochs,
        "stopped_early": epochs < max_epochs,
        "best_val_loss": best[0] if best[2] is not None else None,
        "n_fit": int(n),
        "n_val": int(x_val.shape[0]),
        **history,
    }


# ---- the stage ----------------------------------------------------------------------------------


@dataclass
class CnnConfig:
    """Options of the CNN descriptor (``descriptor=cnn``). See the plugin's README for the design."""

    _target_: str = "tcp_cnn.cnn.Cnn"
    dim: int = 8  # embedding size: the number of features the GP gets
    channels: list[int] = field(default_factory=lambda: list(DEFAULT_CHANNELS))  # conv block widths
    downsample: int = 4  # area-average factor before the network (250 x 100 -> 62 x 25)
    colour: bool = False  # RGB patches (set roi.colour=true as well) instead of gray
    target: str = "auto"  # auto (log where every y > 0, else linear) | log | linear: what the network regresses
    loss: str = "mse"  # mse | gaussian_nll (the head also predicts a log variance)
    max_epochs: int = 40
    patience: int = 8  # epochs without a better validation loss before stopping
    batch_size: int = 64
    lr: float = 3e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.15  # of the training split's frames, held out for early stopping
    augment: bool = True  # random left-right / up-down flips
    seed: int = 0
    threads: int = 1  # torch intra-op threads for fit and transform; 0: the cores this process may use
    # 0: one network, its embedding is the feature; k >= 2: k networks, each trained without one fold of the
    # training frames; the feature is their scalar output (dim 1), out of fold for the training rows
    cross_fit: int = 0


class Cnn:
    """Trainable CNN descriptor: (N, h, w) uint8 gray (or (N, h, w, 3) RGB) patches -> (N, dim) float64.

    Parameters
    ----------
    See :class:`CnnConfig`.

    Attributes
    ----------
    dim : int
        The number of features: the ``dim`` option (the embedding width, ``embed_dim``), or 1 with ``cross_fit``.
    fitted : bool
        True after :meth:`fit` or :meth:`load_state`.
    fit_info : dict
        What the last :meth:`fit` did: epochs, best epoch, losses, time, threads. With ``cross_fit``: each
        network's report in ``networks`` (with its ``fold`` and ``n_held_out``), the total time, and the
        per-network means of epochs, best epoch, ``n_fit``, ``n_val`` and the best validation loss.
    notes : collections.Counter
        Nothing to report (kept for the descriptor contract).

    Raises
    ------
    tcp.core.errors.ConfigError
        (a ``ValueError``) for an option out of range, naming the ``descriptor.<option>`` key.
    """

    trainable = True
    version = "2"  # bump when the training changes: part of the trained-feature cache key (2: cross_fit)

    def __init__(
        self,
        dim=8,
        channels=DEFAULT_CHANNELS,
        downsample=4,
        colour=False,
        target="auto",
        loss="mse",
        max_epochs=40,
        patience=8,
        batch_size=64,
        lr=3e-3,
        weight_decay=1e-4,
        val_fraction=0.15,
        augment=True,
        seed=0,
        threads=1,
        cross_fit=0,
    ):
        from collections import Counter

        def positive_int(name, v, low=1):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ConfigError(f"descriptor.{name} must be an integer >= {low}, got {v!r}")
            return int(v)

        self.embed_dim = positive_int("dim", dim)  # the network's embedding width
        self.channels = tuple(positive_int("channels", c) for c in channels)
        if not self.channels:
            raise ConfigError("descriptor.channels must list at least one conv block width, got []")
        self.downsample = positive_int("downsample", downsample)
        self.colour = bool(colour)
        if target not in TARGETS:
            raise ConfigError(f"descriptor.target={target!r} is unknown; allowed values: {list(TARGETS)}")
        if loss not in LOSSES:
            raise ConfigError(f"descriptor.loss={loss!r} is unknown; allowed values: {list(LOSSES)}")
        self.target, self.loss = target, loss
        self.max_epochs = positive_int("max_epochs", max_epochs)
        self.patience = positive_int("patience", patience)
        self.batch_size = positive_int("batch_size", batch_size, 2)
        for name, v in (("lr", lr), ("weight_decay", weight_decay)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 and (name != "lr" or v > 0)):
                raise ConfigError(
                    f"descriptor.{name} must be a finite number {'> 0' if name == 'lr' else '>= 0'}, got {v!r}"
                )
        self.lr, self.weight_decay = float(lr), float(weight_decay)
        if not (isinstance(val_fraction, (int, float)) and 0 <= val_fraction < 1):
            raise ConfigError(f"descriptor.val_fraction must be in [0, 1), got {val_fraction!r}")
        self.val_fraction = float(val_fraction)
        self.augment = bool(augment)
        self.seed = int(seed)
        self.threads = positive_int("threads", threads, 0)
        self.cross_fit = positive_int("cross_fit", cross_fit, 0)
        if self.cross_fit == 1:
            raise ConfigError(
                "descriptor.cross_fit must be 0 (off: one network) or an integer >= 2 (the number of "
                "cross-fitted networks), got 1"
            )
        refuse_over(f"descriptor.dim={dim!r}", self.embed_dim, MAX_CNN_WIDTH, f"an embedding {self.embed_dim} wide")
        refuse_over(
            f"descriptor.channels={list(channels)!r}",
            max(self.channels),
            MAX_CNN_WIDTH,
            f"a conv block {max(self.channels)} wide",
        )
        refuse_over("descriptor.channels", len(self.channels), MAX_CNN_BLOCKS, f"{len(self.channels)} conv blocks")
        refuse_over(
            f"descriptor.cross_fit={cross_fit!r}", self.cross_fit, MAX_CNN_NETWORKS, f"{self.cross_fit} networks"
        )
        # the features: the embedding of one network, or (cross_fit) the scalar output of k networks
        self.dim = 1 if self.cross_fit else self.embed_dim
        self.notes = Counter()
        self.fit_info: dict = {}
        self._net: CnnNet | None = None
        self._norm: dict | None = None  # input mean/std, target mean/std, input shape
        self._members: list[Cnn] | None = None  # cross_fit: the k single-network stages
        self._scale: dict | None = None  # cross_fit: target_mean, target_std, target_log of all training rows

    # -- contract -----------------------------------------------------------------------------------

    @property
    def fitted(self) -> bool:
        return self._net is not None or self._members is not None

    @property
    def in_channels(self) -> int:
        return 3 if self.colour else 1

    def _n_out(self):
        return 2 if self.loss == "gaussian_nll" else 1

    def _new_net(self):
        return CnnNet(self.in_channels, self.channels, self.embed_dim, self._n_out())

    def _check(self, patches, who):
        return check_colour_patches(patches, who) if self.colour else check_gray_patches(patches, who)

    def min_side(self) -> int:
        """The smallest patch side the network takes: ``downsample * 2 ** len(channels)`` pixels."""
        return self.downsample * 2 ** len(self.channels)

    def fit(self, patches, y, groups=None, progress=False):
        """Train the network on these patches and targets (tcp passes the training split only).

        With ``cross_fit=k``: train the k networks (:meth:`fit_transform_training`, its out-of-fold features
        dropped; tcp calls that method, so the training rows get them).

        Parameters
        ----------
        patches : (N, h, w) uint8 ndarray (or (N, h, w, 3) with ``colour``)
        y : (N,) array_like of float
            The motion target of each patch (> 0 for ``target=log``; ``auto`` takes the log when every y > 0).
        groups : (N,) array_like, optional
            Frame keys: rows of one frame stay on one side of the early-stopping validation split.
        progress : bool
            Show a progress bar over the epochs.

        Returns
        -------
        self
        """
        if self.cross_fit:
            self.fit_transform_training(patches, y, groups=groups, progress=progress)
            return self
        y, use_log, t, t_mean, t_std = self._fit_targets(patches, y)
        n = patches.shape[0]
        val = validation_mask(n, groups, self.val_fraction, self.seed)
        t0 = time.perf_counter()
        with torch_settings(self.threads) as n_threads, torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            x = downsample_patches(patches, self.downsample)
            fit_rows = x[~val]
            mean = fit_rows.mean(axis=(0, 2, 3), dtype=np.float64).astype(np.float32)
            std = fit_rows.std(axis=(0, 2, 3), dtype=np.float64).astype(np.float32)
            std = np.where(std > 1e-6, std, np.float32(1.0)).astype(np.float32)
            xt = torch.from_numpy((x - mean[None, :, None, None]) / std[None, :, None, None])
            tt = torch.from_numpy(((t - t_mean) / t_std).astype(np.float32))
            net = self._new_net()
            info = train_network(
                net,
                xt,
                tt,
                val,
                loss=self.loss,
                max_epochs=self.max_epochs,
                patience=self.patience,
                batch_size=self.batch_size,
                lr=self.lr,
                weight_decay=self.weight_decay,
                augment=self.augment,
                seed=self.seed,
                progress=progress,
            )
        net.eval()
        self._net = net
        self._norm = {
            "input_mean": mean,
            "input_std": std,
            "target_mean": np.float64(t_mean),
            "target_std": np.float64(t_std),
            "target_log": np.asarray(use_log),
            "input_shape": np.asarray(patches.shape[1:], dtype=np.int64),
        }
        self.fit_info = {
            **info,
            "target": "log" if use_log else "linear",
            "fit_time_s": time.perf_counter() - t0,
            "threads": n_threads,
            "n_patches": int(n),
        }
        return self

    def _fit_targets(self, patches, y):
        """Check a fit's input; (y float64, use_log, t = the regressed target, its mean, its std)."""
        self._check(patches, "Cnn.fit")
        n = patches.shape[0]
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (n,):
            raise ValueError(f"Cnn.fit expects targets y of shape ({n},) to match the patches, got shape {y.shape}")
        if n < 2:
            raise ValueError(f"Cnn.fit needs at least 2 patches, got {n}")
        if not np.all(np.isfinite(y)):
            raise ValueError("Cnn.fit expects finite targets y, got NaN or inf")
        h, w = patches.shape[1:3]
        if min(h, w) < self.min_side():
            raise ValueError(
                f"Cnn.fit expects patches of at least {self.min_side()} x {self.min_side()} pixels "
                f"(descriptor.downsample={self.downsample}, {len(self.channels)} pooling blocks), got shape {patches.shape}"
            )
        use_log = self.target == "log" or (self.target == "auto" and bool(np.all(y > 0)))
        if self.target == "log" and np.any(y <= 0):
            raise ValueError(
                f"Cnn.fit with descriptor.target=log expects targets y > 0, got min {y.min():g}; "
                "use descriptor.target=linear (or auto) for a motion feature that can be <= 0"
            )
        t = np.log(y) if use_log else y.copy()
        t_mean, t_std = float(t.mean()), float(t.std())
        if not t_std > 0:
            raise ValueError("Cnn.fit expects targets that vary, got a constant y")
        return y, use_log, t, t_mean, t_std

    def _member(self, j: int, use_log: bool) -> "Cnn":
        """Cross-fitted network ``j``: a single-network stage of this config, seed ``seed + j``, with the log
        decided once for all (``target=auto`` on a fold's rows could decide otherwise)."""
        return Cnn(
            dim=self.embed_dim,
            channels=self.channels,
            downsample=self.downsample,
            colour=self.colour,
            target="log" if use_log else "linear",
            loss=self.loss,
            max_epochs=self.max_epochs,
            patience=self.patience,
            batch_size=self.batch_size,
            lr=self.lr,
            weight_decay=self.weight_decay,
            val_fraction=self.val_fraction,
            augment=self.augment,
            seed=self.seed + j,
            threads=self.threads,
            cross_fit=0,
        )

    def fit_transform_training(self, patches, y, groups=None, progress=False) -> np.ndarray:
        """Fit on the training rows and return the features *these rows* reach the GP with.

        With ``cross_fit=k`` the rows are dealt into k folds by group (:func:`cross_fit_folds`, seed
        ``seed``), network j is trained on the rows outside fold j (a single-network fit, seed ``seed + j``),
        and a row of fold j gets network j's output: out of fold, from a network that never saw the row or
        its frame. :meth:`transform` gives any other row the mean of the k outputs. Without cross-fitting:
        :meth:`fit`, then :meth:`transform` of the same patches (in-sample embeddings).

        Parameters
        ----------
        patches, y, groups, progress
            As for :meth:`fit`.

        Returns
        -------
        X : (N, dim) float64 ndarray
            With ``cross_fit``: ``dim`` = 1, the predicted target (log y for ``target=log``) standardised by the
            mean and std of all N rows' targets.
        """
        if not self.cross_fit:
            return self.fit(patches, y, groups=groups, progress=progress).transform(patches)
        y, use_log, t, t_mean, t_std = self._fit_targets(patches, y)
        n, k = patches.shape[0], self.cross_fit
        g = None if groups is None else np.asarray(groups).astype(str)
        folds = cross_fit_folds(n, k, g, self.seed)
        self._scale = {
            "target_mean": np.float64(t_mean),
            "target_std": np.float64(t_std),
            "target_log": np.asarray(use_log),
        }
        members, infos, oof = [], [], np.empty((n, 1), dtype=np.float64)
        t0 = time.perf_counter()
        for j in range(k):
            fit_rows, held = np.flatnonzero(folds != j), np.flatnonzero(folds == j)
            m = self._member(j, use_log).fit(
                patches[fit_rows], y[fit_rows], groups=None if g is None else g[fit_rows], progress=progress
            )
            oof[held, 0] = self._standardised_prediction(m, patches[held])
            members.append(m)
            infos.append({**m.fit_info, "fold": j, "n_held_out": int(held.size)})
        self._members, self._net, self._norm = members, None, None
        self.fit_info = {
            "cross_fit": k,
            "target": "log" if use_log else "linear",
            "n_patches": int(n),
            "fit_time_s": time.perf_counter() - t0,
            "threads": infos[0]["threads"],
            "networks": infos,
            **_mean_fit_info(infos),
        }
        return oof

    def _standardised_prediction(self, member: "Cnn", patches) -> np.ndarray:
        """``member``'s predicted target (log or linear units) on the scale of all training rows: (N,) float64."""
        s = self._scale
        return (member._predict_t(patches) - float(s["target_mean"])) / float(s["target_std"])

    def transform(self, patches):
        """The features of each patch: the ``dim``-wide embedding, or (``cross_fit``) the k networks' mean output.

        Parameters
        ----------
        patches : (N, h, w) uint8 ndarray (or (N, h, w, 3) with ``colour``), of the fitted patch size

        Returns
        -------
        X : (N, dim) float64 ndarray
            The embedding: values in (-1, 1). With ``cross_fit``: (N, 1), the mean over the k networks of the
            predicted target standardised as in :meth:`fit_transform_training`.
        """
        self._check(patches, "Cnn.transform")
        if not self.fitted:
            raise NotFittedError(
                "Cnn.transform: the CNN descriptor is not fitted; call fit(patches, y) on the training "
                "split first, or load_state(arrays) with the weights a trained model.npz carries"
            )
        if self._members is not None:
            if patches.shape[0] == 0:
                return np.empty((0, 1), dtype=np.float64)
            z = np.mean([self._standardised_prediction(m, patches) for m in self._members], axis=0)
            return z[:, None].astype(np.float64)
        shape = tuple(int(s) for s in self._norm["input_shape"])
        if tuple(patches.shape[1:]) != shape:
            raise ValueError(
                f"Cnn.transform expects patches of shape (N, {', '.join(map(str, shape))}) (the size it was "
                f"fitted on), got shape {patches.shape}"
            )
        out = np.empty((patches.shape[0], self.embed_dim), dtype=np.float64)
        if patches.shape[0] == 0:
            return out
        mean, std = self._norm["input_mean"], self._norm["input_std"]
        with torch_settings(self.threads), torch.no_grad():
            for b in range(0, patches.shape[0], 256):
                x = (downsample_patches(patches[b : b + 256], self.downsample) - mean[None, :, None, None]) / std[
                    None, :, None, None
                ]
                out[b : b + 256] = self._net(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)))[0].numpy()
        return out

    def _predict_t(self, patches) -> np.ndarray:
        """The regressed target (log y for a log target) the network predicts: (N,) float64."""
        if self._members is not None:
            s = self._scale
            return self.transform(patches)[:, 0] * float(s["target_std"]) + float(s["target_mean"])
        X = self.transform(patches)
        with torch.no_grad():
            z = self._net.head(torch.from_numpy(X.astype(np.float32)))[:, 0].double().numpy()
        return z * float(self._norm["target_std"]) + float(self._norm["target_mean"])

    def predict_target(self, patches) -> np.ndarray:
        """The network's own prediction of the target (in target units; cross_fit: the k networks' mean in
        the regressed units, transformed back), for diagnostics."""
        t = self._predict_t(patches)
        log = self._scale["target_log"] if self._members is not None else self._norm["target_log"]
        return np.exp(t) if bool(log) else t

    def feature_names(self):
        return ["cnn_pred"] if self.cross_fit else [f"cnn_{i}" for i in range(self.embed_dim)]

    # -- state (model.npz carries it; no pickle) ------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The fitted state as named arrays: ``net/<parameter>`` (float32; batch-norm counters int64) and the
        input/target standardisation. :meth:`load_state` on a stage of the same config restores it."""
        if not self.fitted:
            raise NotFittedError("Cnn.state_arrays: the CNN descriptor is not fitted; nothing to save")
        if self._members is not None:  # k networks: each one's state under member<j>/, and the shared target scale
            arrays = {f"member{j}/{k}": v for j, m in enumerate(self._members) for k, v in m.state_arrays().items()}
            arrays.update({k: np.asarray(v).copy() for k, v in self._scale.items()})
            arrays["cross_fit"] = np.asarray(len(self._members), dtype=np.int64)
            arrays["format"] = np.array(CROSS_FIT_STATE_FORMAT)
            return arrays
        arrays = {f"net/{k}": v.detach().cpu().numpy().copy() for k, v in self._net.state_dict().items()}
        arrays.update({k: np.asarray(v).copy() for k, v in self._norm.items()})
        arrays["format"] = np.array(STATE_FORMAT)
        return arrays

    def load_state(self, arrays) -> "Cnn":
        """Restore the state :meth:`state_arrays` returned; ``ValueError`` naming any mismatch with this config."""
        arrays = dict(arrays)
        fmt = str(np.asarray(arrays.get("format", "")))
        want_fmt = CROSS_FIT_STATE_FORMAT if self.cross_fit else STATE_FORMAT
        if fmt != want_fmt:
            saved = {STATE_FORMAT: "descriptor.cross_fit=0", CROSS_FIT_STATE_FORMAT: "descriptor.cross_fit >= 2"}
            why = (
                f" (saved with {saved[fmt]}; this config has descriptor.cross_fit={self.cross_fit})"
                if fmt in saved
                else ""
            )
            raise ValueError(
                f"Cnn.load_state expects a state of format {want_fmt!r} (from Cnn.state_arrays), got {fmt!r}{why}"
            )
        if self.cross_fit:
            return self._load_cross_fit_state(arrays)
        net = self._new_net()
        want = net.state_dict()
        have = {k[4:]: v for k, v in arrays.items() if k.startswith("net/")}
        missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
        if missing or extra:
            raise ValueError(
                f"Cnn.load_state: the saved weights do not fit the network this config builds "
                f"(dim={self.embed_dim}, channels={list(self.channels)}, colour={self.colour}, loss={self.loss!r}): "
                f"missing {missing[:5]}, unexpected {extra[:5]}"
            )
        for k, v in want.items():
            if tuple(np.shape(have[k])) != tuple(v.shape):
                raise ValueError(
                    f"Cnn.load_state: net/{k} has shape {tuple(np.shape(have[k]))}, the config "
                    f"(dim={self.embed_dim}, channels={list(self.channels)}) builds {tuple(v.shape)}"
                )
        net.load_state_dict({k: torch.as_tensor(np.asarray(have[k])).to(want[k].dtype) for k in want})
        net.eval()
        norm = {}
        for k in ("input_mean", "input_std", "target_mean", "target_std", "target_log", "input_shape"):
            if k not in arrays:
                raise ValueError(f"Cnn.load_state: the state lacks {k!r}")
            norm[k] = np.asarray(arrays[k])
        if norm["input_mean"].shape != (self.in_channels,):
            raise ValueError(
                f"Cnn.load_state: input_mean has shape {norm['input_mean'].shape}, expected ({self.in_channels},) "
                f"for colour={self.colour}"
            )
        norm["input_mean"] = norm["input_mean"].astype(np.float32)
        norm["input_std"] = norm["input_std"].astype(np.float32)
        self._net, self._norm = net, norm
        self._members = self._scale = None
        return self

    def _load_cross_fit_state(self, arrays) -> "Cnn":
        """:meth:`load_state` of a ``cross_fit`` state: the k networks and the shared target scale."""
        k = int(np.asarray(arrays.get("cross_fit", -1)))
        if k != self.cross_fit:
            raise ValueError(
                f"Cnn.load_state: the state holds {k} cross-fitted networks, this config has "
                f"descriptor.cross_fit={self.cross_fit}"
            )
        scale = {}
        for key in ("target_mean", "target_std", "target_log"):
            if key not in arrays:
                raise ValueError(f"Cnn.load_state: the state lacks {key!r}")
            scale[key] = np.asarray(arrays[key])
        members = []
        for j in range(k):
            prefix = f"member{j}/"
            sub = {name[len(prefix) :]: v for name, v in arrays.items() if name.startswith(prefix)}
            if not sub:
                raise ValueError(
                    f"Cnn.load_state: the state lacks network {j} ({prefix}...) of descriptor.cross_fit={k}"
                )
            members.append(self._member(j, bool(scale["target_log"])).load_state(sub))
        self._members, self._scale, self._net, self._norm = members, scale, None, None
        return self

    def __repr__(self):
        return (
            f"Cnn(dim={self.embed_dim}, channels={list(self.channels)}, downsample={self.downsample}, colour={self.colour}, "
            f"target={self.target!r}, loss={self.loss!r}, max_epochs={self.max_epochs}, seed={self.seed}, "
            f"cross_fit={self.cross_fit}, fitted={self.fitted})"
        )


def _mean_fit_info(infos) -> dict:
    """Per-network means of a cross-fit's numeric fit report (epochs, best epoch, rows: to 0.1; the best
    validation loss); each network's own numbers stay in ``fit_info["networks"]``."""
    out = {}
    for key in ("epochs", "best_epoch", "n_fit", "n_val", "best_val_loss"):
        values = [i.get(key) for i in infos]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            out[key] = float(np.mean(values)) if key == "best_val_loss" else round(float(np.mean(values)), 1)
    return out


def stage_specs():
    """Entry point of group ``tcp.stages`` (see this distribution's pyproject.toml)."""
    return [
        StageSpec(
            "descriptor",
            "cnn",
            CnnConfig,
            "small CNN trained from scratch on the ROI patches against the target; its 8-d embedding (or, with "
            "cross_fit, the out-of-fold prediction) feeds the GPs",
        )
    ]
