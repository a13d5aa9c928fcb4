"""DAE shape features: an MLP autoencoder (Sec. 3.2, 4.1, 5.2 of the paper).

Architecture (``hidden = [h1, h2]``, input size 2N, latent size p)::

    encoder  c_n -> Linear(2N, h1) [-> BN] -> ReLU -> Linear(h1, h2) [-> BN] -> ReLU
                 -> Linear(h2, p) -> sigmoid = s          (s = sig(W c + b), Sec. 3.2)
    decoder  s   -> Linear(p, h2) [-> BN] -> ReLU -> Linear(h2, h1) [-> BN] -> ReLU
                 -> Linear(h1, 2N) = c_n_hat              (linear output)

``[-> BN]`` is ``BatchNorm1d`` after each hidden linear layer, enabled by
``batch_norm = true`` (the experiment's variant, Sec. 5.2; "after each layer" in the paper,
here after each hidden layer so the latent keeps the form s = sig(W h + b)).
s lies in (0, 1)^p.

Normalisation (not described by the paper): c_n = (c - mean_) / scale_ with the
per-coordinate training mean ``mean_ (2N,)`` and ONE global scalar ``scale_`` = the largest
absolute centred training coordinate, so the training data lie in [-1, 1]. The decoder output
is LINEAR on these coordinates and is mapped back with c_hat = c_n_hat * scale_ + mean_.
Why: a single scalar keeps the geometry (loss in normalised space = pixel MSE / scale_**2, so
training minimises the reported reconstruction error), never divides by the zero spread of a
clamped end, and a linear output neither saturates at the extremes of the training set nor
forbids shapes slightly outside it, as a sigmoid output on (0, 1)-scaled targets would. See
:mod:`rodexp.plugins.features.normalize`.

Training: MSE on normalised coordinates, Adam, mini-batches of ``batch_size`` 500 (the
paper's), a held-out ``val_fraction`` for early stopping and the choice of the weights (the
best validation loss is kept). The paper gives Adam at lr 1e-3 and no budget. rodexp counts
the budget in **gradient steps**, not epochs (``steps`` = 4000 whatever the number of
shapes; ``max_epochs`` an optional cap on passes over the data), because measured on the
sim rod the error depends on the number of steps, not on the passes: with 50 epochs, 4,000
shapes at batch 500 gave 400 steps and a DAE worse than PCA at p = 6 (0.0047 L against
0.0041 L, paper_sim; 1.07 to 1.41 x PCA on all three layouts measured), while 4,000 steps
reach 0.0012 L (0.20 to 0.28 x PCA; docs/features.md). The validation loss is evaluated
every ``eval_every`` steps, so the patience (``patience`` evaluations without a better
loss) is a fixed share of the budget at every data size, that is more epochs the fewer the
shapes (the old per-epoch patience stopped fits of a few thousand shapes, and the noisier
BatchNorm variant in particular, after a few dozen steps). Learning rate ``lr_schedule``:

* ``plateau`` (default): ``lr`` = 3e-3, times ``lr_factor`` 0.3 after ``lr_patience`` = 5
  evaluations without a validation loss 0.1 % below the best; the fit stops (reason
  ``lr_min``) when it would fall below ``lr * lr_final_ratio``, else after ``steps``;
* ``cosine``: from ``lr`` to ``lr * lr_final_ratio`` over the ``steps``;
* ``constant``: the paper's (with ``lr=0.001``).

Measured (docs/features.md, 4,000 steps, 4,000 shapes): plateau and cosine at 3e-3 are
within 10 % of each other (each better in 2 of 4 cases: paper_sim and dual_arm at p = 4, 6);
the choice of plateau, and that lr 1e-3 (the paper's) is 1.5 to 2 times worse at the same
budget, batches of 250 better per step but slower per sample on a CPU and hidden [128, 64]
faster and worse, come from measurements made while choosing the defaults whose tables were
not kept. The BatchNorm variant trains far better than before (paper_sim p = 4: 0.0034 m
against 0.0138 m with the old 50 epochs, which stopped at epoch 40) but not as well as the
plain one on paper_sim (3.4 x its error).

``history_`` holds per evaluation ``step``, ``epoch`` (passes so far), ``lr``,
``train_loss`` (mean since the last evaluation) and ``val_loss``, and ``budget``
(:attr:`budget_`: steps planned and done, passes, the best step, and why the fit stopped:
``steps``, ``max_epochs``, ``patience`` or ``lr_min``). Deterministic for a given ``seed``:
the torch RNG is seeded in a forked RNG state (the global state is left untouched) and
torch runs on ``num_threads`` threads (1 by default) during fit.

Inference: after fit / load the weights are copied once into float64 NumPy arrays, with
BatchNorm (eval mode) folded into the preceding linear layer and the normalisation folded
into the first encoder and last decoder layers, so ``encode`` / ``decode`` never call torch:
one centerline (N = 100, default sizes) encodes in 32 to 40 us (2-core machine at load
averages 1 to 8; docs/features.md).
The torch model stays available as ``model_`` (``encode_torch`` / ``decode_torch`` are the
reference). torch is imported only inside fit, a ``.pt`` save or load, and ``model_`` after
an ``.npz`` load (built on first use), never at module import: a saved ``.npz`` DAE (what the
feature cache and ``train_features`` write) loads and encodes with NumPy alone.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .base import FeaturesBase, FeaturesInputError
from .normalize import denormalize, fit_center_scale, normalize
from .serialization import (
    FeaturesFileError,
    check_meta,
    check_shape,
    make_meta,
    read_npz,
    read_torch,
    save_npz,
    seal,
    verify_sha256,
)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """Overflow-free logistic function."""
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0, out=x)


_ACTS = {"relu": _relu, "sigmoid": _sigmoid, "linear": None}


def mlp_forward(x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray, str]]) -> np.ndarray:
    """NumPy MLP: ``x (M, d_in)``, layers of ``(W^T (d_in, d_out), b (d_out,), activation)``."""
    for Wt, b, act in layers:
        x = x @ Wt
        x += b
        fn = _ACTS[act]
        if fn is not None:
            x = fn(x)
    return x


#: BatchNorm1d's default eps, the one :meth:`DAEFeatures._build` uses
BN_EPS = 1e-5


def fold_state(state: dict[str, np.ndarray], hidden: list[int], batch_norm: bool,
               ) -> tuple[list[tuple[np.ndarray, np.ndarray, str]],
                          list[tuple[np.ndarray, np.ndarray, str]]]:
    """NumPy layers (encoder, decoder) from a state_dict (arrays) of the architecture that
    :meth:`DAEFeatures._build` makes: float64 ``(W^T, b, activation)`` per linear layer, each
    BatchNorm (eval mode) folded into the linear layer before it. Needs no torch, so a saved
    ``.npz`` DAE loads without it; a fitted or ``.pt``-loaded model is folded the same way."""
    per_block = 3 if batch_norm else 2  # Linear [BN] ReLU

    def part(prefix: str, n_blocks: int, last_act: str):
        layers = []
        for i in range(n_blocks + 1):
            k = i * per_block
            W = np.asarray(state[f"{prefix}.{k}.weight"], dtype=np.float64)
            b = np.asarray(state[f"{prefix}.{k}.bias"], dtype=np.float64)
            if i == n_blocks:
                layers.append((np.ascontiguousarray(W.T), b.copy(), last_act))
                break
            if batch_norm:
                g = np.asarray(state[f"{prefix}.{k + 1}.weight"], dtype=np.float64)
                beta = np.asarray(state[f"{prefix}.{k + 1}.bias"], dtype=np.float64)
                mu = np.asarray(state[f"{prefix}.{k + 1}.running_mean"], dtype=np.float64)
                var = np.asarray(state[f"{prefix}.{k + 1}.running_var"], dtype=np.float64)
                a = g / np.sqrt(var + BN_EPS)
                W, b = W * a[:, None], a * (b - mu) + beta
            layers.append((np.ascontiguousarray(W.T), b.copy(), "relu"))
        return layers

    n = len(hidden)
    return part("encoder", n, "sigmoid"), part("decoder", n, "linear")


def _sealed_arrays(state: dict[str, Any], mean: Any) -> dict[str, Any]:
    """What the checksum of a DAE file covers: every state_dict tensor and the mean."""
    return {**{f"state_dict/{k}": v for k, v in state.items()}, "mean": mean}


LR_SCHEDULES = ("plateau", "cosine", "constant")
#: plateau schedule: a validation loss counts as better only if it beats the best so far by
#: this fraction (smaller changes are noise of the mini-batch order)
PLATEAU_MIN_IMPROVEMENT = 1e-3


class Plateau:
    """Reduce-on-plateau learning rate: start at ``lr``; after ``patience`` evaluations in a
    row without a validation loss ``PLATEAU_MIN_IMPROVEMENT`` below the best so far, multiply
    it by ``factor``; ``done`` once it would fall below ``lr * final_ratio``."""

    def __init__(self, lr: float, factor: float, patience: int, final_ratio: float) -> None:
        self.lr, self.factor, self.patience = lr, factor, patience
        self.min_lr = lr * final_ratio
        self.best, self.waited, self.done = float("inf"), 0, False

    def update(self, loss: float) -> float:
        """Record one validation ``loss``; returns the learning rate from now on."""
        if loss < self.best * (1.0 - PLATEAU_MIN_IMPROVEMENT):
            self.best, self.waited = loss, 0
            return self.lr
        self.waited += 1
        if self.waited >= self.patience:
            self.waited = 0
            if self.lr * self.factor < self.min_lr * (1.0 - 1e-12):
                self.done = True
            else:
                self.lr *= self.factor
        return self.lr


def lr_at(step: int, total: int, lr: float, schedule: str, final_ratio: float) -> float:
    """Learning rate of gradient step ``step`` (0-based) of ``total`` for the schedules fixed
    in advance: ``constant`` keeps ``lr``; ``cosine`` goes from ``lr`` at step 0 to
    ``lr * final_ratio`` at the last step, lr_t = lr (r + (1 - r) (1 + cos(pi t / (total - 1)))
    / 2). (``plateau`` depends on the validation losses: :class:`Plateau`.)"""
    if schedule == "constant" or total <= 1:
        return lr
    if schedule != "cosine":
        raise ValueError(f"lr_at knows the fixed schedules cosine and constant, got {schedule!r}")
    x = min(max(step / (total - 1), 0.0), 1.0)
    return lr * (final_ratio + (1.0 - final_ratio) * 0.5 * (1.0 + math.cos(math.pi * x)))


def step_budget(steps: int, max_epochs: int | None, n_train: int, batch_size: int,
                batch_norm: bool = False) -> int:
    """Gradient steps of a fit: ``steps``, or the steps of ``max_epochs`` passes over
    ``n_train`` shapes in batches of ``batch_size`` if that is fewer (a last batch of one is
    skipped with BatchNorm)."""
    if max_epochs is None:
        return int(steps)
    full, rest = divmod(int(n_train), int(batch_size))
    per_epoch = full + (1 if rest >= (2 if batch_norm else 1) else 0)
    return int(min(steps, max(per_epoch, 1) * max_epochs))


class DAEFeatures(FeaturesBase):
    """Nonlinear shape features from an MLP autoencoder (see the module docstring).

    Learned: ``mean_ (2N,)``, ``scale_`` (float), ``model_`` (torch encoder/decoder, eval
    mode), ``history_`` ({"train_loss": [...], "val_loss": [...]}), ``best_epoch_``,
    ``fit_seconds_``, ``n_points_`` (N).
    """

    default_name = "dae"

    @dataclass
    class Config:
        p: int = 4  # latent size
        hidden: list[int] = field(default_factory=lambda: [256, 64])  # encoder; decoder mirrors
        batch_norm: bool = False  # BatchNorm1d after each hidden layer (experiment, Sec. 5.2)
        lr: float = 3e-3  # peak Adam learning rate (paper: 1e-3, constant; module docstring)
        lr_schedule: str = "plateau"  # plateau | cosine | constant (the paper's)
        lr_final_ratio: float = 0.01  # plateau: stop below lr * this; cosine: the last lr / lr
        lr_factor: float = 0.3  # plateau: lr *= lr_factor on a plateau
        lr_patience: int = 5  # plateau: evaluations without a better validation loss
        batch_size: int = 500  # paper
        steps: int = 4000  # gradient steps: the budget, whatever the number of shapes
        max_epochs: int | None = None  # optional cap on passes over the training set
        eval_every: int = 100  # gradient steps between validation losses (curves, stopping)
        val_fraction: float = 0.1  # held out for early stopping and the best weights
        patience: int = 10  # evaluations without a better validation loss before stopping
        seed: int = 0
        num_threads: int = 1  # torch threads during fit; 1 makes results reproducible
        progress: bool = True  # tqdm bar during fit

        def validate(self) -> None:
            if self.p < 1:
                raise ValueError(f"p must be >= 1, got {self.p}")
            if not self.hidden or any(h < 1 for h in self.hidden):
                raise ValueError(
                    f"hidden must be a non-empty list of sizes >= 1, got {self.hidden}"
                )
            if not 0.0 <= self.val_fraction < 1.0:
                raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
            for key in ("batch_size", "steps", "eval_every", "patience", "lr_patience",
                        "num_threads"):
                if getattr(self, key) < 1:
                    raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
            if self.max_epochs is not None and self.max_epochs < 1:
                raise ValueError(f"max_epochs must be >= 1 or null (no cap), got {self.max_epochs}")
            if not self.lr > 0:
                raise ValueError(f"lr must be > 0, got {self.lr}")
            if self.lr_schedule not in LR_SCHEDULES:
                raise ValueError(
                    f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got "
                    f"{self.lr_schedule!r}"
                )
            if not 0.0 < self.lr_final_ratio <= 1.0:
                raise ValueError(f"lr_final_ratio must be in (0, 1], got {self.lr_final_ratio}")
            if not 0.0 < self.lr_factor < 1.0:
                raise ValueError(f"lr_factor must be in (0, 1), got {self.lr_factor}")

    n_points_: int | None = None
    _model: Any = None  # the torch model (``model_``), built lazily after an .npz load
    _state: dict[str, np.ndarray] | None = None  # its state_dict as arrays (.npz load)

    # -- model -----------------------------------------------------------------------------
    def _build(self, D: int) -> Any:
        import torch.nn as nn

        def block(d_in: int, d_out: int) -> list[Any]:
            mods: list[Any] = [nn.Linear(d_in, d_out)]
            if self.cfg.batch_norm:
                mods.append(nn.BatchNorm1d(d_out))
            mods.append(nn.ReLU())
            return mods

        hidden = [int(h) for h in self.cfg.hidden]
        enc: list[Any] = []
        d = D
        for h in hidden:
            enc += block(d, h)
            d = h
        enc += [nn.Linear(d, self.p), nn.Sigmoid()]
        dec: list[Any] = []
        d = self.p
        for h in reversed(hidden):
            dec += block(d, h)
            d = h
        dec.append(nn.Linear(d, D))
        return nn.ModuleDict({"encoder": nn.Sequential(*enc), "decoder": nn.Sequential(*dec)})

    @property
    def model_(self) -> Any:
        """The torch model (eval mode). After loading an ``.npz`` file it is built from the
        stored state_dict on first use (this imports torch); inference never needs it."""
        if self._model is None and self._state is not None:
            import torch

            with torch.random.fork_rng(devices=[]):
                model = self._build(2 * int(self.n_points_))
            model.load_state_dict({k: torch.from_numpy(np.array(v))
                                   for k, v in self._state.items()})
            model.eval()
            self._model = model
        return self._model

    @model_.setter
    def model_(self, model: Any) -> None:
        self._model = model

    def _set_model(self, model: Any, mean: np.ndarray, scale: float) -> None:
        model.eval()
        self.model_ = model
        state = {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}
        enc, dec = fold_state(state, [int(h) for h in self.cfg.hidden], self.cfg.batch_norm)
        self._set_layers(enc, dec, mean, scale)

    def _set_layers(self, enc: list, dec: list, mean: np.ndarray, scale: float) -> None:
        self.mean_ = np.ascontiguousarray(mean, dtype=np.float64)
        self.scale_ = float(scale)
        # fold the normalisation into the first and last layers (float64, no cancellation
        # worth speaking of): W (c - mean) / scale + b = (W / scale) c + (b - W mean / scale)
        Wt, b, act = enc[0]
        enc[0] = (np.ascontiguousarray(Wt / self.scale_), b - (self.mean_ / self.scale_) @ Wt, act)
        Wt, b, act = dec[-1]
        dec[-1] = (np.ascontiguousarray(Wt * self.scale_), b * self.scale_ + self.mean_, act)
        self._enc_layers, self._dec_layers = enc, dec
        self.n_points_ = self.mean_.shape[0] // 2

    # -- fit -------------------------------------------------------------------------------
    def _fit(self, C: np.ndarray) -> None:
        import torch

        cfg = self.cfg
        M, D = C.shape
        n_val = int(round(cfg.val_fraction * M)) if cfg.val_fraction > 0 else 0
        if n_val >= M - 1:
            raise FeaturesInputError(
                f"features {self.name!r}: val_fraction = {cfg.val_fraction} leaves fewer than 2 "
                f"of {M} centerlines for training"
            )
        mean, scale = fit_center_scale(C)
        Xn = normalize(C, mean, scale).astype(np.float32)
        order = np.random.default_rng(cfg.seed).permutation(M)
        X_val = torch.from_numpy(Xn[order[:n_val]])
        X_tr = torch.from_numpy(Xn[order[n_val:]])

        t0 = time.perf_counter()
        old_threads = torch.get_num_threads()
        torch.set_num_threads(cfg.num_threads)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(cfg.seed)
                model = self._build(D)
                gen = torch.Generator().manual_seed(cfg.seed)
                history = self._train(model, X_tr, X_val, gen)
        finally:
            torch.set_num_threads(old_threads)
        self.fit_seconds_ = time.perf_counter() - t0
        self.history_ = history
        self.best_epoch_ = history["budget"]["best_epoch"]
        self._set_model(model, mean, scale)

    def planned_steps(self, n_train: int) -> int:
        """The gradient-step budget for ``n_train`` training shapes: ``steps``, or fewer where
        ``max_epochs`` passes over the data end first (:func:`step_budget`)."""
        return step_budget(self.cfg.steps, self.cfg.max_epochs, n_train,
                           min(self.cfg.batch_size, n_train), self.cfg.batch_norm)

    def _train(self, model: Any, X_tr: Any, X_val: Any, gen: Any) -> dict[str, Any]:
        """Mini-batch Adam for the planned number of steps (see "Training" in the module
        docstring); loads the best weights into ``model``; returns the history."""
        import torch
        from tqdm.auto import tqdm

        cfg = self.cfg
        n_tr, n_val = int(X_tr.shape[0]), int(X_val.shape[0])
        bs = min(cfg.batch_size, n_tr)
        T = self.planned_steps(n_tr)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        loss_fn = torch.nn.MSELoss()
        enc, dec = model["encoder"], model["decoder"]
        hist: dict[str, Any] = {"step": [], "epoch": [], "lr": [], "train_loss": [],
                                "val_loss": []}
        best, best_step, best_epoch, best_state, waited = float("inf"), 0, 0.0, None, 0
        stop = "steps"
        bar = tqdm(total=T, desc=f"fit {self.name}", disable=not cfg.progress, leave=False,
                   unit="step")
        plateau = (Plateau(cfg.lr, cfg.lr_factor, cfg.lr_patience, cfg.lr_final_ratio)
                   if cfg.lr_schedule == "plateau" else None)
        step, seen, epoch_pos, epochs_done = 0, 0, 0, 0
        perm = torch.randperm(n_tr, generator=gen)
        run_loss, run_n = 0.0, 0
        model.train()
        while step < T:
            if epoch_pos >= n_tr:  # a new pass over the training set, reshuffled
                perm = torch.randperm(n_tr, generator=gen)
                epoch_pos = 0
                epochs_done += 1
            idx = perm[epoch_pos:epoch_pos + bs]
            epoch_pos += bs
            if idx.numel() < 2 and cfg.batch_norm:
                continue  # BatchNorm cannot train on a batch of one (not counted as a step)
            lr = (plateau.lr if plateau is not None
                  else lr_at(step, T, cfg.lr, cfg.lr_schedule, cfg.lr_final_ratio))
            for group in opt.param_groups:
                group["lr"] = lr
            xb = X_tr[idx]
            opt.zero_grad(set_to_none=True)
            loss = loss_fn(dec(enc(xb)), xb)
            loss.backward()
            opt.step()
            step += 1
            seen += idx.numel()
            run_loss += float(loss.detach()) * idx.numel()
            run_n += idx.numel()
            if step % cfg.eval_every and step < T:
                continue
            train_loss = run_loss / max(run_n, 1)
            run_loss, run_n = 0.0, 0
            if n_val:
                model.eval()
                with torch.no_grad():
                    val_loss = float(loss_fn(dec(enc(X_val)), X_val))
                model.train()
            else:
                val_loss = float("nan")
            for key, v in (("step", step), ("epoch", round(seen / n_tr, 4)), ("lr", lr),
                           ("train_loss", train_loss), ("val_loss", val_loss)):
                hist[key].append(v)
            bar.update(step - bar.n)
            bar.set_postfix(train=f"{train_loss:.2e}", val=f"{val_loss:.2e}", refresh=False)
            crit = val_loss if n_val else train_loss
            if crit < best:
                best, best_step, best_epoch, waited = crit, step, round(seen / n_tr, 4), 0
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            else:
                waited += 1
                if waited >= cfg.patience and step < T:
                    stop = "patience"
                    break
            if plateau is not None:
                plateau.update(crit)
                if plateau.done and step < T:
                    stop = "lr_min"
                    break
        bar.close()
        if stop == "steps" and T < cfg.steps:
            stop = "max_epochs"
        if best_state is not None:
            model.load_state_dict(best_state)
        hist["budget"] = {
            "steps_planned": T, "steps": step, "epochs": round(seen / n_tr, 4),
            "stop_reason": stop, "best_step": best_step,
            "best_epoch": best_epoch,
            "best_val_loss": best if n_val else float("nan"),
            "n_train": n_tr, "n_val": n_val, "batch_size": bs,
            "lr_schedule": cfg.lr_schedule, "lr": cfg.lr,
            "lr_last": plateau.lr if plateau is not None else lr,
            "eval_every": cfg.eval_every, "patience": cfg.patience,
        }
        return hist

    @property
    def budget_(self) -> dict[str, Any]:
        """How the last fit used its budget: ``steps_planned``, ``steps``, ``epochs``,
        ``stop_reason`` (``steps``: the budget ran out; ``max_epochs``: the epoch cap ended
        it; ``patience``: no better validation loss in ``patience`` evaluations;
        ``lr_min``: the plateau schedule would go below ``lr * lr_final_ratio``),
        ``best_step``, ``best_epoch``, ``best_val_loss``, ``n_train``, ``n_val``,
        ``batch_size``, ... (stored in saved files too, inside ``history_``; the wall time is
        ``fit_seconds_``, not stored: a fit is reproducible, its duration is not)."""
        self._check_fitted()
        return dict(self.history_.get("budget", {}))

    # -- inference (NumPy fast path) -------------------------------------------------------
    def _encode(self, C: np.ndarray) -> np.ndarray:
        return mlp_forward(C, self._enc_layers)  # normalisation folded into layer 1

    def _decode(self, S: np.ndarray) -> np.ndarray:
        return mlp_forward(S, self._dec_layers)  # de-normalisation folded into the last layer

    def encode_torch(self, C: np.ndarray) -> np.ndarray:
        """Reference encode through the torch model (float32), ``C (M, 2N)`` -> ``(M, p)``."""
        import torch

        self._check_fitted()
        x = torch.from_numpy(normalize(np.asarray(C, float), self.mean_, self.scale_)).float()
        with torch.no_grad():
            return self.model_["encoder"](x).double().numpy()

    def decode_torch(self, S: np.ndarray) -> np.ndarray:
        """Reference decode through the torch model (float32), ``S (M, p)`` -> ``(M, 2N)``."""
        import torch

        self._check_fitted()
        with torch.no_grad():
            out = self.model_["decoder"](torch.from_numpy(np.asarray(S, float)).float())
        return denormalize(out.double().numpy(), self.mean_, self.scale_)

    # -- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model to one file, sealed with the SHA-256 of its content
        (:func:`~.serialization.seal`): JSON metadata, the state_dict and the mean. Returns
        the path.

        * ``path`` ending in ``.pt``: a torch file, read with ``weights_only=True``;
        * any other path (``.npz`` appended if missing): a pickle-free NumPy ``.npz``, read
          **without torch** (:meth:`load` folds the layers with NumPy; the torch model is
          built only if ``model_`` is used). The feature cache and ``train_features`` write
          this form: a job that loads a cached DAE does not import torch (issue 17).

        Both hold the same arrays under the same checksum (float32 tensors as arrays)."""
        self._check_fitted()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = make_meta("dae", self._config_dict(), n_points=self.n_points_, p=self.p,
                         scale=self.scale_, history=self.history_,
                         best_epoch=self.best_epoch_)
        if path.suffix != ".pt":
            if self._model is None:  # loaded from .npz and never built: the arrays read
                state = {k: np.asarray(v) for k, v in (self._state or {}).items()}
            else:
                state = {k: v.detach().cpu().numpy()
                         for k, v in self._model.state_dict().items()}
            arrays = {**{f"state_dict/{k}": v for k, v in state.items()},
                      "mean": np.asarray(self.mean_, dtype=np.float64)}
            return save_npz(path, seal(meta, arrays), arrays)
        import torch

        state = {k: v.detach().cpu() for k, v in self.model_.state_dict().items()}
        mean = torch.from_numpy(self.mean_.copy())
        meta = seal(meta, _sealed_arrays(state, mean))
        payload = {"meta": json.dumps(meta), "state_dict": state, "mean": mean}
        torch.save(payload, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> DAEFeatures:
        """Read a file written by :meth:`save` (``.npz``: NumPy only; otherwise a torch
        file, ``weights_only=True``); checks format, version, every array's shape against
        the architecture in the file's config, and the checksum (FeaturesFileError naming
        the file)."""
        if Path(path).suffix == ".npz":
            return cls._load_npz(path)
        import torch

        payload = read_torch(path)
        meta = check_meta(payload["meta"], "dae", path)
        obj = cls(**meta["config"])
        N = int(meta["n_points"])
        if int(meta["p"]) != obj.p:
            raise FeaturesFileError(f"{path}: metadata says p = {meta['p']}, config {obj.p}")
        state = payload.get("state_dict")
        mean = payload.get("mean")
        if not isinstance(state, dict) or mean is None:
            raise FeaturesFileError(f"{path}: 'state_dict' or 'mean' is missing")
        check_shape("mean", mean, (2 * N,), path)
        obj._check_state(state, obj._state_shapes(2 * N), path)
        verify_sha256(meta, _sealed_arrays(state, mean), path)
        with torch.random.fork_rng(devices=[]):
            model = obj._build(2 * N)
        model.load_state_dict(state)
        obj._set_meta(meta)
        obj._set_model(model, mean.double().numpy(), float(meta["scale"]))
        return obj

    @classmethod
    def _load_npz(cls, path: str | Path) -> DAEFeatures:
        meta, arrays = read_npz(path)
        check_meta(meta, "dae", path)
        obj = cls(**meta["config"])
        N = int(meta["n_points"])
        if int(meta["p"]) != obj.p:
            raise FeaturesFileError(f"{path}: metadata says p = {meta['p']}, config {obj.p}")
        if "mean" not in arrays:
            raise FeaturesFileError(f"{path}: 'mean' is missing")
        check_shape("mean", arrays["mean"], (2 * N,), path)
        state = {k[len("state_dict/"):]: v for k, v in arrays.items()
                 if k.startswith("state_dict/")}
        obj._check_state(state, obj._state_shapes(2 * N), path)
        verify_sha256(meta, arrays, path)
        obj._set_meta(meta)
        enc, dec = fold_state(state, [int(h) for h in obj.cfg.hidden], obj.cfg.batch_norm)
        obj._state = state
        obj._set_layers(enc, dec, arrays["mean"], float(meta["scale"]))
        return obj

    def _state_shapes(self, D: int) -> dict[str, tuple[int, ...]]:
        """The state_dict shapes of :meth:`_build` (``D = 2N``), without torch."""
        dims_enc = [D, *[int(h) for h in self.cfg.hidden], self.p]
        dims_dec = dims_enc[::-1]
        per_block = 3 if self.cfg.batch_norm else 2
        shapes: dict[str, tuple[int, ...]] = {}
        for prefix, dims in (("encoder", dims_enc), ("decoder", dims_dec)):
            for i in range(len(dims) - 1):
                k = i * per_block
                shapes[f"{prefix}.{k}.weight"] = (dims[i + 1], dims[i])
                shapes[f"{prefix}.{k}.bias"] = (dims[i + 1],)
                if self.cfg.batch_norm and i < len(dims) - 2:
                    for name in ("weight", "bias", "running_mean", "running_var"):
                        shapes[f"{prefix}.{k + 1}.{name}"] = (dims[i + 1],)
                    shapes[f"{prefix}.{k + 1}.num_batches_tracked"] = ()
        return shapes

    def _check_state(self, state: Any, expected: dict[str, tuple[int, ...]], path: Any) -> None:
        if not isinstance(state, dict):
            raise FeaturesFileError(f"{path}: 'state_dict' is missing")
        missing = sorted(set(expected) - set(state))
        extra = sorted(set(state) - set(expected))
        if missing or extra:
            raise FeaturesFileError(
                f"{path}: state_dict does not match the configured architecture "
                f"(hidden = {self.cfg.hidden}, batch_norm = {self.cfg.batch_norm}); "
                f"missing: {missing or 'none'}, unexpected: {extra or 'none'}"
            )
        for key, shape in expected.items():
            check_shape(key, state[key], shape, path)

    def _set_meta(self, meta: dict[str, Any]) -> None:
        self.history_ = meta.get("history", {"train_loss": [], "val_loss": []})
        self.best_epoch_ = meta.get("best_epoch", -1)
        self.fit_seconds_ = float("nan")
