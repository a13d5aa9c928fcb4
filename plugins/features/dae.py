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

Normalisation (not described by the paper; NOTES.md): c_n = (c - mean_) / scale_ with the
per-coordinate training mean ``mean_ (2N,)`` and ONE global scalar ``scale_`` = the largest
absolute centred training coordinate, so the training data lie in [-1, 1]. The decoder output
is LINEAR on these coordinates and is mapped back with c_hat = c_n_hat * scale_ + mean_.
Why: a single scalar keeps the geometry (loss in normalised space = pixel MSE / scale_**2, so
training minimises the reported reconstruction error), never divides by the zero spread of a
clamped end, and a linear output neither saturates at the extremes of the training set nor
forbids shapes slightly outside it, as a sigmoid output on (0, 1)-scaled targets would. See
:mod:`rodexp.plugins.features.normalize`.

Training: MSE on normalised coordinates, Adam (``lr`` 1e-3), mini-batches of ``batch_size``
500 (the paper's), at most ``max_epochs`` epochs, early stopping when the loss on a held-out
``val_fraction`` of the data has not improved for ``patience`` epochs (the best weights are
kept). Deterministic for a given ``seed``: the torch RNG is seeded in a forked RNG state
(the global state is left untouched) and torch runs on ``num_threads`` threads (1 by
default) during fit. ``history_`` holds ``train_loss`` and ``val_loss`` per epoch.

Inference: after fit / load the weights are copied once into float64 NumPy arrays, with
BatchNorm (eval mode) folded into the preceding linear layer and the normalisation folded
into the first encoder and last decoder layers, so ``encode`` / ``decode`` never call torch:
one centerline (N = 100, default sizes) encodes in about 55 us (2-core machine under load).
The torch model stays available as ``model_`` (``encode_torch`` / ``decode_torch`` are the
reference). torch is imported only inside fit, save and load, never at module import.
"""

from __future__ import annotations

import json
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
    read_torch,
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


def fold_sequential(seq: Any) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Turn an eval-mode ``nn.Sequential`` of Linear / BatchNorm1d / ReLU / Sigmoid into
    NumPy layers, folding each BatchNorm into the linear layer before it (float64)."""
    import torch.nn as nn

    layers: list[list[Any]] = []
    for m in seq:
        if isinstance(m, nn.Linear):
            W = m.weight.detach().double().numpy()
            b = m.bias.detach().double().numpy()
            layers.append([W, b, "linear"])
        elif isinstance(m, nn.BatchNorm1d):
            W, b, _ = layers[-1]
            a = m.weight.detach().double().numpy() / np.sqrt(
                m.running_var.detach().double().numpy() + m.eps
            )
            mu = m.running_mean.detach().double().numpy()
            layers[-1][0] = W * a[:, None]
            layers[-1][1] = a * (b - mu) + m.bias.detach().double().numpy()
        elif isinstance(m, nn.ReLU):
            layers[-1][2] = "relu"
        elif isinstance(m, nn.Sigmoid):
            layers[-1][2] = "sigmoid"
        else:  # pragma: no cover - only the modules built below occur
            raise TypeError(f"cannot fold module {m!r}")
    return [(np.ascontiguousarray(W.T), b.copy(), act) for W, b, act in layers]


def _sealed_arrays(state: dict[str, Any], mean: Any) -> dict[str, Any]:
    """What the checksum of a DAE file covers: every state_dict tensor and the mean."""
    return {**{f"state_dict/{k}": v for k, v in state.items()}, "mean": mean}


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
        lr: float = 1e-3  # Adam learning rate (paper)
        batch_size: int = 500  # paper
        max_epochs: int = 50  # 40,000 shapes at N = 100: about 1 s per epoch, one thread
        val_fraction: float = 0.1  # held out for early stopping
        patience: int = 10  # epochs without a better validation loss before stopping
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
            for key in ("batch_size", "max_epochs", "patience", "num_threads"):
                if getattr(self, key) < 1:
                    raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
            if not self.lr > 0:
                raise ValueError(f"lr must be > 0, got {self.lr}")

    n_points_: int | None = None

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

    def _set_model(self, model: Any, mean: np.ndarray, scale: float) -> None:
        model.eval()
        self.model_ = model
        self.mean_ = np.ascontiguousarray(mean, dtype=np.float64)
        self.scale_ = float(scale)
        enc = fold_sequential(model["encoder"])
        dec = fold_sequential(model["decoder"])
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
        n_tr = X_tr.shape[0]

        t0 = time.perf_counter()
        old_threads = torch.get_num_threads()
        torch.set_num_threads(cfg.num_threads)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(cfg.seed)
                model = self._build(D)
                gen = torch.Generator().manual_seed(cfg.seed)
                history, best_epoch = self._train(model, X_tr, X_val, n_tr, gen)
        finally:
            torch.set_num_threads(old_threads)
        self.history_ = history
        self.best_epoch_ = best_epoch
        self.fit_seconds_ = time.perf_counter() - t0
        self._set_model(model, mean, scale)

    def _train(self, model: Any, X_tr: Any, X_val: Any, n_tr: int, gen: Any) -> tuple[dict, int]:
        import torch
        from tqdm.auto import tqdm

        cfg = self.cfg
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        loss_fn = torch.nn.MSELoss()
        enc, dec = model["encoder"], model["decoder"]
        history: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
        best, best_epoch, best_state, waited = float("inf"), -1, None, 0
        bs = min(cfg.batch_size, n_tr)
        bar = tqdm(range(cfg.max_epochs), desc=f"fit {self.name}", disable=not cfg.progress,
                   leave=False, unit="epoch")
        for epoch in bar:
            model.train()
            perm = torch.randperm(n_tr, generator=gen)
            total = 0.0
            seen = 0
            for start in range(0, n_tr, bs):
                idx = perm[start:start + bs]
                if idx.numel() < 2 and cfg.batch_norm:
                    continue  # BatchNorm cannot train on a batch of one; reshuffled next epoch
                xb = X_tr[idx]
                opt.zero_grad(set_to_none=True)
                loss = loss_fn(dec(enc(xb)), xb)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * idx.numel()
                seen += idx.numel()
            train_loss = total / max(seen, 1)
            if X_val.shape[0]:
                model.eval()
                with torch.no_grad():
                    val_loss = float(loss_fn(dec(enc(X_val)), X_val))
                model.train()
            else:
                val_loss = float("nan")
            history["train_loss"].append(train_loss)
            history["val_loss"].append(val_loss)
            bar.set_postfix(train=f"{train_loss:.2e}", val=f"{val_loss:.2e}", refresh=False)
            crit = val_loss if X_val.shape[0] else train_loss
            if crit < best:
                best, best_epoch, waited = crit, epoch, 0
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            else:
                waited += 1
                if waited >= cfg.patience:
                    break
        bar.close()
        if best_state is not None:
            model.load_state_dict(best_state)
        return history, best_epoch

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
        """Write one torch file: JSON metadata, the state_dict and the normalisation, sealed
        with the SHA-256 of that content (:func:`~.serialization.seal`).

        Read back with :meth:`load` (``torch.load(..., weights_only=True)``). Returns the path.
        """
        import torch

        self._check_fitted()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = make_meta("dae", self._config_dict(), n_points=self.n_points_, p=self.p,
                         scale=self.scale_, history=self.history_,
                         best_epoch=self.best_epoch_)
        state = {k: v.detach().cpu() for k, v in self.model_.state_dict().items()}
        mean = torch.from_numpy(self.mean_.copy())
        meta = seal(meta, _sealed_arrays(state, mean))
        payload = {"meta": json.dumps(meta), "state_dict": state, "mean": mean}
        torch.save(payload, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> DAEFeatures:
        """Read a file written by :meth:`save` with ``weights_only=True``; checks format,
        version, every tensor's shape against the architecture in the file's config, and the
        checksum (FeaturesFileError naming the file)."""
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
        with torch.random.fork_rng(devices=[]):
            model = obj._build(2 * N)
        expected = model.state_dict()
        missing = sorted(set(expected) - set(state))
        extra = sorted(set(state) - set(expected))
        if missing or extra:
            raise FeaturesFileError(
                f"{path}: state_dict does not match the configured architecture "
                f"(hidden = {obj.cfg.hidden}, batch_norm = {obj.cfg.batch_norm}); "
                f"missing: {missing or 'none'}, unexpected: {extra or 'none'}"
            )
        for key, ref in expected.items():
            check_shape(key, state[key], tuple(ref.shape), path)
        verify_sha256(meta, _sealed_arrays(state, mean), path)
        model.load_state_dict(state)
        obj.history_ = meta.get("history", {"train_loss": [], "val_loss": []})
        obj.best_epoch_ = meta.get("best_epoch", -1)
        obj.fit_seconds_ = float("nan")
        obj._set_model(model, mean.double().numpy(), float(meta["scale"]))
        return obj
