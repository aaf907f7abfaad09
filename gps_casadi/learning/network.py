"""The neural-network policy π_θ(x) and its supervised fit (paper eq. 18).

An MLP (hidden layers of 50 with ReLU, Xavier-initialized, as in the paper) between fixed input
and output normalizations. The fit minimizes the mean squared error of normalized inputs,
Σ ‖u − π_θ(x)‖² over the samples, with Adam and a learning rate decaying geometrically from
``lr`` to ``lr_final``; it is deterministic under a seed. ``policy.pt`` holds plain tensors and
dicts only, so it loads with ``torch.load(..., weights_only=True)``.

Where and how the fit runs is a :class:`FitPlan` (``gps.train.precision``, ``execution.device``,
``execution.fit_threads``; decision record 0037): a :class:`Trainer` fits the policy's own float64
network (the paper's fit) or a float32 / CUDA copy whose weights the float64 policy takes.
"""

from __future__ import annotations

import copy
import hashlib
import io
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import InputError
from ..formats.rundir import check_policy_bytes, record_policy, sha256_file
from ..spec.problem import Problem
from ..spec.settings import MAX_WIDTH
from ..util.atomic import atomic_write
from ..util.files import read_bytes
from ..util.parallel import DaskExecutor

Projector = Callable[[torch.Tensor], torch.Tensor]  # a batch of inputs (model units) -> its projection


@dataclass(frozen=True)
class TimeHead:
    """The final time a free-final-time policy predicts from the initial state:

        t_f = c_0 + Σ_i c_i (x_0,i − μ_i) / σ_i,

    fitted by ridge regression on the (x_0, t_f) of GPS's trajectory updates (:func:`fit_time_head`).
    The input policy π_θ(x_k) stays a state feedback; the time only sets the node spacing
    t_k = k t_f / (K − 1) of its rollouts (docs/model-language.md)."""

    mean: np.ndarray
    std: np.ndarray
    coef: np.ndarray  # (nx + 1,): c_0, then c

    def __call__(self, x0: np.ndarray) -> np.ndarray:
        """t_f for every row of x0 ((n, nx) → (n,); (nx,) → ())."""
        z = (np.asarray(x0, dtype=float) - self.mean) / self.std
        return self.coef[0] + z @ self.coef[1:]

    def to_file(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist(), "coef": self.coef.tolist()}

    @classmethod
    def from_file(cls, d: dict) -> TimeHead:
        return cls(np.array(d["mean"]), np.array(d["std"]), np.array(d["coef"]))


def fit_time_head(X0: np.ndarray, T: np.ndarray, ridge: float = 1e-3) -> TimeHead:
    """Ridge least squares min ‖F c − T‖² + λ ‖c_{1:}‖², F = [1, (x_0 − μ)/σ] (the intercept is
    not shrunk; λ keeps it well-posed with fewer trajectories than states)."""
    X0, T = np.asarray(X0, dtype=float), np.asarray(T, dtype=float)
    mean, std = X0.mean(axis=0), X0.std(axis=0)
    std = np.where(std < 1e-8, 1.0, std)
    F = np.hstack([np.ones((len(X0), 1)), (X0 - mean) / std])
    reg = ridge * np.eye(F.shape[1])
    reg[0, 0] = 0.0
    coef = np.linalg.solve(F.T @ F + reg * len(X0), F.T @ T)
    return TimeHead(mean, std, coef)


class Policy(nn.Module):
    """u = σ_u · MLP((x − μ_x) / σ_x) + μ_u (and, with a free final time, a :class:`TimeHead`)."""

    # buffers registered in __init__ (nn.Module.__getattr__ is typed Tensor | Module)
    x_mean: torch.Tensor
    x_std: torch.Tensor
    u_mean: torch.Tensor
    u_std: torch.Tensor

    def __init__(self, nx: int, nu: int, hidden: list[int], activation: str = "relu"):
        super().__init__()
        self.nx, self.nu, self.hidden, self.activation = nx, nu, list(hidden), activation
        act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
        layers: list[nn.Module] = []
        width = nx
        for h in hidden:
            layers += [nn.Linear(width, h), act()]
            width = h
        layers.append(nn.Linear(width, nu))
        self.net = nn.Sequential(*layers)
        for m in self.net:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        self.register_buffer("x_mean", torch.zeros(nx, dtype=torch.float64))
        self.register_buffer("x_std", torch.ones(nx, dtype=torch.float64))
        self.register_buffer("u_mean", torch.zeros(nu, dtype=torch.float64))
        self.register_buffer("u_std", torch.ones(nu, dtype=torch.float64))
        self.double()
        self.time_head: TimeHead | None = None  # set by GPS with a free final time

    def set_normalization(self, x: np.ndarray, u: np.ndarray) -> None:
        """Mean and std of the training data; constant components get std 1 (no blow-up)."""
        for name, arr in (("x", x), ("u", u)):
            mean, std = arr.mean(axis=0), arr.std(axis=0)
            std = np.where(std < 1e-8, 1.0, std)
            getattr(self, f"{name}_mean").copy_(torch.as_tensor(mean))
            getattr(self, f"{name}_std").copy_(torch.as_tensor(std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.x_mean) / self.x_std) * self.u_std + self.u_mean

    def normalized(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.x_mean) / self.x_std)

    def __call__(self, x):  # numpy in, numpy out; tensors pass through
        if isinstance(x, np.ndarray):
            with torch.no_grad():
                return super().__call__(torch.as_tensor(x, dtype=torch.float64)).numpy()
        return super().__call__(x)

    def layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(W, b) of every affine layer, in order (float64 copies): the MLP is
        h_{i+1} = act(W_i h_i + b_i), no activation after the last."""
        return [
            (m.weight.detach().double().numpy().copy(), m.bias.detach().double().numpy().copy())
            for m in self.net
            if isinstance(m, nn.Linear)
        ]

    def normalization(self) -> dict[str, np.ndarray]:
        """x_mean, x_std, u_mean, u_std (float64 copies)."""
        return {n: getattr(self, n).detach().double().numpy().copy() for n in ("x_mean", "x_std", "u_mean", "u_std")}

    def to_file(self) -> dict:
        data = {
            "format": "gps-casadi policy v1",
            "nx": self.nx,
            "nu": self.nu,
            "hidden": self.hidden,
            "activation": self.activation,
            "state_dict": self.state_dict(),
        }
        if self.time_head is not None:
            data["time_head"] = self.time_head.to_file()
        return data

    @classmethod
    def from_file(cls, data: dict, nx: int | None = None, nu: int | None = None, name: str = "policy") -> Policy:
        """The policy in ``data`` (a loaded policy.pt). Its architecture is read from the tensors,
        not from the metadata, and checked (against the model's ``nx``/``nu`` when given, widths
        bounded) before anything is allocated: a file can only make us build what it holds."""
        arch = architecture(data, name)
        want = (nx if nx is not None else arch.nx, nu if nu is not None else arch.nu)
        if (arch.nx, arch.nu) != want:
            raise InputError(
                f"{name}: policy maps {arch.nx} -> {arch.nu}, the model has nx = {want[0]}, nu = {want[1]}"
            )
        pol = cls(arch.nx, arch.nu, list(arch.hidden), arch.activation)
        try:
            pol.load_state_dict(data["state_dict"])
        except (RuntimeError, KeyError, TypeError) as exc:
            raise InputError(
                f"{name}: state_dict does not fit the network ({str(exc).splitlines()[0][:200]})"
            ) from None
        # one NaN weight made `rollout` run 15 minutes: a policy holds finite numbers only
        bad = [k for k, t in pol.state_dict().items() if not bool(torch.isfinite(t).all())]
        if bad:
            raise InputError(f"{name}: non-finite values in {', '.join(bad[:3])}; a policy holds finite weights")
        flat = [k for k in ("x_std", "u_std") if not bool((getattr(pol, k) > 0).all())]
        if flat:
            raise InputError(f"{name}: {', '.join(flat)} must be > 0 (the normalization divides by it)")
        if "time_head" in data:
            try:
                pol.time_head = TimeHead.from_file(data["time_head"])
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise InputError(f"{name}: time_head must hold mean, std and coef arrays ({exc})") from None
        return pol


MAX_LAYERS = 64


@dataclass(frozen=True)
class Architecture:
    nx: int
    nu: int
    hidden: tuple[int, ...]
    activation: str


def architecture(data: object, name: str = "policy") -> Architecture:
    """The network a policy.pt holds, from the shapes of its tensors: Linear layers
    ``net.0, net.2, ...`` chained width to width, widths within MAX_WIDTH, the normalization
    buffers of the input and output sizes, and metadata (if any) that agrees with them."""
    if not isinstance(data, dict) or not isinstance(data.get("state_dict"), dict):
        raise InputError(f"{name}: not a gps-casadi policy file (no state_dict)")
    sd = data["state_dict"]
    weights = []
    for i in range(0, 2 * MAX_LAYERS + 1, 2):
        w, b = sd.get(f"net.{i}.weight"), sd.get(f"net.{i}.bias")
        if w is None:
            break
        if not (
            isinstance(w, torch.Tensor) and isinstance(b, torch.Tensor) and w.ndim == 2 and b.shape == (w.shape[0],)
        ):
            raise InputError(f"{name}: layer net.{i} is not a Linear layer (weight/bias shapes)")
        weights.append(w)
    if not weights or len(weights) > MAX_LAYERS:
        raise InputError(f"{name}: expected 1..{MAX_LAYERS} Linear layers, found {len(weights)}")
    for a, b in zip(weights, weights[1:], strict=False):
        if b.shape[1] != a.shape[0]:
            raise InputError(f"{name}: layer widths do not chain ({tuple(a.shape)} then {tuple(b.shape)})")
    nx, nu = int(weights[0].shape[1]), int(weights[-1].shape[0])
    hidden = tuple(int(w.shape[0]) for w in weights[:-1])
    if any(h > MAX_WIDTH for h in hidden) or max(nx, nu) > MAX_WIDTH:
        raise InputError(f"{name}: widths {[nx, *hidden, nu]} exceed {MAX_WIDTH}")
    for buf, n in (("x_mean", nx), ("x_std", nx), ("u_mean", nu), ("u_std", nu)):
        t = sd.get(buf)
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != (n,):
            raise InputError(f"{name}: buffer {buf} must have shape ({n},)")
    activation = data.get("activation", "relu")
    if activation not in ("relu", "tanh"):
        raise InputError(f"{name}: activation must be relu or tanh, got {activation!r}")
    meta_hidden = data.get("hidden", list(hidden))
    claimed = (
        data.get("nx", nx),
        data.get("nu", nu),
        tuple(meta_hidden) if isinstance(meta_hidden, (list, tuple)) else meta_hidden,
    )
    if claimed != (nx, nu, hidden):
        raise InputError(
            f"{name}: metadata claims nx={claimed[0]}, nu={claimed[1]}, hidden={claimed[2]}, "
            f"the tensors hold nx={nx}, nu={nu}, hidden={list(hidden)}"
        )
    return Architecture(nx, nu, hidden, str(activation))


def save_policy(policy: Policy, path: str | Path, extra: dict | None = None) -> None:
    """``policy.pt``: plain tensors and dicts only (loads with ``weights_only=True``), atomically.
    In a run directory the sha256 of the bytes written is recorded in its manifest before the
    file is renamed into place (torch.save's bytes differ between two saves of one policy, so
    only the bytes as written can be checked later: :func:`load_policy`)."""
    data = policy.to_file()
    if extra:
        data.update(extra)

    def write(tmp: str) -> None:
        torch_save(data, tmp)
        record_policy(Path(path), sha256_file(Path(tmp)))

    atomic_write(path, write, suffix=".pt")


def torch_save(obj: object, path: str) -> None:
    """``torch.save(obj, path)``; when it fails, once more through a Python file object, whose
    OSError says why ("No space left on device") where torch's own writer says only
    ``unexpected pos 704 vs 598``."""
    try:
        torch.save(obj, path)
    except RuntimeError:
        with open(path, "wb") as fh:
            torch.save(obj, fh)


def torch_load(path: str | Path, data: bytes | None = None) -> Any:
    """``torch.load(path, weights_only=True)`` of a regular file within the binary limit, read
    once (``data``: its bytes, already read); a FIFO, a device or an oversized file is refused
    in one line before torch opens anything."""
    if data is None:
        data = read_bytes(path, "binary")
    return torch.load(io.BytesIO(data), weights_only=True)


def load_policy(path: str | Path, nx: int | None = None, nu: int | None = None) -> tuple[Policy, dict]:
    """A policy.pt (plain tensors only, ``weights_only``), checked against ``nx``/``nu`` when given
    and, in a run directory, against the sha256 its manifest records (the bytes read are the
    bytes hashed and loaded)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no policy file (a run directory holds policy.pt after `gps-casadi run`)")
    raw = read_bytes(path, "binary")  # a FIFO or device would block or never end; a size limit
    check_policy_bytes(path, raw)
    try:
        data = torch_load(path, raw)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a damaged or foreign file
        raise InputError(
            f"{path}: not a readable policy file ({type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]})"
        ) from None
    return Policy.from_file(data, nx, nu, str(path)), data


def policy_fingerprint(path: str | Path) -> str:
    """sha256 of a policy file's content (every tensor's dtype, shape and bytes, and the metadata),
    not of its bytes: torch.save names its archive after the (temporary) file it writes, so two
    saves of one policy differ as files. Raises like torch.load for a damaged file, and
    :class:`InputError` for one that is not a regular file within the limit."""
    h = hashlib.sha256()
    _feed(h, torch_load(path))
    return h.hexdigest()


def _feed(h: Any, obj: object) -> None:
    if isinstance(obj, torch.Tensor):
        h.update(f"T{obj.dtype}{tuple(obj.shape)}".encode())
        h.update(obj.detach().cpu().contiguous().numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            h.update(repr(k).encode())
            _feed(h, obj[k])
        h.update(b"}")
    elif isinstance(obj, list | tuple):
        h.update(b"[")
        for v in obj:
            _feed(h, v)
        h.update(b"]")
    else:
        h.update(repr(obj).encode())


def make_optimizer(policy: Policy | nn.Module, lr: float) -> torch.optim.Optimizer:
    """Adam; the fused kernel where this torch has it (measured 1.5 vs 1.9 ms per step here)."""
    try:
        return torch.optim.Adam(policy.parameters(), lr=lr, fused=True)
    except (TypeError, RuntimeError):  # older torch or no fused CPU kernel
        return torch.optim.Adam(policy.parameters(), lr=lr)


@dataclass
class FitResult:
    loss_first: float
    loss_last: float
    steps: int
    seconds: float
    # (step, intra-op threads from that step on) wherever a fit's ``threads_at`` changed them
    thread_changes: tuple[tuple[int, int], ...] = ()


def fit(
    policy: Policy,
    optimizer: torch.optim.Optimizer,
    x: np.ndarray,
    u: np.ndarray,
    steps: int,
    batch: int,
    lr: float,
    lr_final: float,
    seed: int,
    loss: ProjectedLoss | None = None,
    weights: np.ndarray | None = None,
) -> FitResult:
    """Adam on the normalized MSE; the learning rate decays geometrically lr → lr_final.

    In float64 on the CPU, on the policy's own network (the paper's fit, and the golden one);
    :class:`Trainer` chooses the precision, device and threads. ``loss``: the MSE of the
    deployed policy's output instead of (or beside) the network's (:class:`ProjectedLoss`).
    ``weights`` (one per row, mean 1): the weighted MSE mean_i w_i ‖ŷ_i − y_i‖² / n_y
    (gps.train.polish_weights); None is the plain mean, bit for bit."""
    # A 50-wide MLP gains nothing from intra-op threads, and on a loaded machine OpenMP's spinning
    # threads make every step 10-50x slower (docs/decisions/0037: 2-84x measured with the 2 cores
    # shared); one thread is also bitwise reproducible.
    torch.set_num_threads(1)
    X = torch.as_tensor(x, dtype=torch.float64)
    Y = (torch.as_tensor(u, dtype=torch.float64) - policy.u_mean) / policy.u_std
    # one gather of [x, u] rows per step instead of two (random rows are cache misses); the
    # column slices feed the same values to the same kernels: the fit is bitwise unchanged
    W = _weight_column(weights, X)
    net = policy.normalized if loss is None else loss.net(policy.normalized, policy)
    XY = torch.cat([X, *([Y] if loss is None else loss.targets(Y)), *W], dim=1)
    return _adam_steps(net, optimizer, XY, X.shape[1], steps, batch, lr, lr_final, seed, weighted=bool(W))


def _weight_column(weights: np.ndarray | None, like: torch.Tensor) -> list[torch.Tensor]:
    """[the (n, 1) column of row weights] in ``like``'s dtype, or [] without weights; refused
    unless one finite, non-negative weight per row."""
    if weights is None:
        return []
    w = np.asarray(weights, dtype=float)
    if w.shape != (like.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0):
        low = f", min {np.min(w):g}" if w.size else ""
        raise ValueError(f"fit weights: expected {like.shape[0]} finite weights >= 0, got shape {w.shape}{low}")
    return [torch.as_tensor(w, dtype=like.dtype)[:, None]]


@dataclass(frozen=True)
class ProjectedLoss:
    """The fit's loss through the deployed projection (``gps.train.polish_loss``, decision record
    0046), in the fit's scaled units y = (u − μ_u)/σ_u:

        projected:  mean ‖(Proj(π_θ(x)) − u)/σ_u‖²
        both:       ½ mean ‖(Proj(π_θ(x)) − u)/σ_u‖² + ½ mean ‖(π_θ(x) − u)/σ_u‖²

    Proj acts on inputs in the model's units, where the constraints are. ``both`` keeps the raw
    network near the labels where the projection's Jacobian is rank-deficient (outside 𝒰 the
    projected loss does not see the normal direction). Both are the mean over the columns of
    :meth:`net`'s output against :meth:`targets` (the batch's rows drawn as for the raw loss)."""

    projection: Projector
    with_raw: bool = False

    def net(
        self, net: Callable[[torch.Tensor], torch.Tensor], policy: Policy, like: torch.Tensor | None = None
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """z ↦ (Proj(σ_u net(z) + μ_u) − μ_u)/σ_u, followed by net(z) itself with ``with_raw``;
        σ_u, μ_u in the dtype and device of ``like`` (the trained copy's), else the policy's."""
        mean, std = policy.u_mean, policy.u_std
        if like is not None:
            mean, std = mean.to(dtype=like.dtype, device=like.device), std.to(dtype=like.dtype, device=like.device)
        projection, with_raw = self.projection, self.with_raw

        def deployed(z: torch.Tensor) -> torch.Tensor:
            n = net(z)
            d = (projection(n * std + mean) - mean) / std
            return torch.cat([d, n], dim=1) if with_raw else d

        return deployed

    def targets(self, Y: torch.Tensor) -> list[torch.Tensor]:
        """The columns :meth:`net`'s output is compared with: y, or y twice with ``with_raw``."""
        return [Y, Y] if self.with_raw else [Y]


def _adam_steps(
    net: Callable[[torch.Tensor], torch.Tensor],
    optimizer: torch.optim.Optimizer,
    XY: torch.Tensor,
    nx: int,
    steps: int,
    batch: int,
    lr: float,
    lr_final: float,
    seed: int,
    weighted: bool = False,
    threads_at: Callable[[], int] | None = None,
) -> FitResult:
    """``steps`` Adam steps on mean((net(x) − y)²) over batches of rows of ``XY = [x, y]`` drawn
    uniformly with replacement by a CPU generator seeded ``seed`` (the same rows on any device and
    in any precision), the learning rate lr · decay^step, decay = (lr_final / lr)^(1 / (steps − 1)).
    ``weighted``: the last column of XY is each row's weight w, the loss mean(w (net(x) − y)²).
    ``threads_at()``, asked every :data:`THREAD_POLL_STEPS` steps: the intra-op threads from
    then on (the polish widens to the spare worker's core once its task ends); the changes are
    in the result."""
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(seed)
    n = XY.shape[0]
    on_cpu = XY.device.type == "cpu"
    decay = (lr_final / lr) ** (1.0 / max(steps - 1, 1))
    losses = []
    changes: list[tuple[int, int]] = []
    for step in range(steps):
        if threads_at is not None and step % THREAD_POLL_STEPS == 0:
            wanted = max(1, threads_at())
            if wanted != torch.get_num_threads():
                torch.set_num_threads(wanted)
                changes.append((step, wanted))
        for g in optimizer.param_groups:
            g["lr"] = lr * decay**step
        idx = torch.randint(0, n, (min(batch, n),), generator=gen)
        rows = XY[idx if on_cpu else idx.to(XY.device, non_blocking=True)]
        if weighted:
            loss = torch.mean(rows[:, -1:] * (net(rows[:, :nx]) - rows[:, nx:-1]) ** 2)
        else:
            loss = torch.mean((net(rows[:, :nx]) - rows[:, nx:]) ** 2)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if step < 50 or step >= steps - 200:
            losses.append(loss.item())
    first = float(np.mean(losses[: min(50, len(losses))]))
    last = float(np.mean(losses[-min(200, len(losses)) :]))
    return FitResult(first, last, steps, time.perf_counter() - t0, tuple(changes))


# How often a fit with ``threads_at`` asks for its threads: ~2 s of the rocket's polish steps,
# against the spare worker's 4 min of tasks (record 0066; a poll is one Future.done()).
THREAD_POLL_STEPS = 500


PRECISIONS: dict[str, torch.dtype] = {"float64": torch.float64, "float32": torch.float32}


@dataclass(frozen=True)
class FitPlan:
    """Where and how the fit runs: the training network's precision (``float64``, ``float32``),
    the torch device (``cpu``, ``cuda``) and the intra-op threads on the CPU. The deployed policy
    is float64 on the CPU whatever the plan (:class:`Trainer`)."""

    precision: str = "float64"
    device: str = "cpu"
    threads: int = 1

    @property
    def native(self) -> bool:
        """The paper's fit: float64 on the CPU, Adam on the policy's own parameters."""
        return self.precision == "float64" and self.device == "cpu"


def idle_cores(executor: object | None) -> int:
    """The local cores the trajectory updates' workers leave idle while the fit runs (they wait
    for it): the pool's worker count bounded by ``os.cpu_count()``, all local cores when the
    workers are a Dask cluster's (the updates ran elsewhere), 1 in this process alone."""
    cores = os.cpu_count() or 1
    if executor is None:
        return 1
    if isinstance(executor, DaskExecutor):
        return cores
    return max(1, min(int(getattr(executor, "workers", 1)), cores))


def fit_plan(
    precision: str,
    device: str,
    threads: int | str,
    paper: bool,
    executor: object | None = None,
    where: str = "problem",
    alone: bool = True,
) -> FitPlan:
    """The settings ``gps.train.precision``, ``execution.device`` and ``execution.fit_threads``
    resolved (decision record 0037). ``paper`` (``ptr.scaling: none``): ``auto`` is float64 on
    the CPU, the paper's fit, bitwise as before; under a scaled PTR ``auto`` is float32 (1.5-2.4×
    fewer seconds per step at 3×50 to 3×256, one thread, the same final loss to ~1 %) and
    ``cuda`` where torch finds a CUDA device. ``fit_threads`` 0: :func:`idle_cores`; ``auto``: the
    idle cores for a fit that runs ``alone`` (GPS's own, while the workers wait) off the native
    float64 path, else one thread (the native path's bits; a baseline or a lockstep member, whose
    fit shares the cores).
    ``device: cuda`` on a machine without CUDA is refused naming the key (``where``: the
    problem file)."""
    cuda = torch.cuda.is_available()
    if device == "cuda" and not cuda:
        raise InputError(
            f"{where}: execution.device: expected auto or cpu on this machine, got cuda "
            "(torch.cuda.is_available() is False)"
        )
    if device == "auto":
        device = "cuda" if cuda and not paper else "cpu"
    if precision == "auto":
        precision = "float64" if paper else "float32"
    if threads == "auto":
        native = precision == "float64" and device == "cpu"
        threads = idle_cores(executor) if alone and not native else 1
    assert isinstance(threads, int)
    return FitPlan(precision, device, threads if threads > 0 else idle_cores(executor))


def problem_fit_plan(problem: Problem, executor: object | None = None, alone: bool = True) -> FitPlan:
    """:func:`fit_plan` of a problem's settings (``paper``: ``ptr.scaling: none``; ``alone``: the
    fit has the cores the workers leave idle to itself)."""
    ex = problem.settings.execution
    return fit_plan(
        problem.gps.train.precision,
        ex.device,
        ex.fit_threads,
        problem.ptr.scaling == "none",
        executor,
        problem.file,
        alone,
    )


class Trainer:
    """The fit's state from one GPS iteration to the next: the deployed policy (float64, CPU),
    the network Adam trains and Adam's moments (warm-started across iterations and kept in the
    checkpoints, so a resumed run is bitwise an uninterrupted one).

    :attr:`FitPlan.native` trains the policy's own network, the paper's fit bit for bit. Else
    a copy of the network in the plan's precision on its device is trained, the inputs normalized
    in float64 once before the cast, and after every fit the policy's weights are set to the
    copy's, widened to float64 exactly: the policy deployed (policy.pt, float64, format
    unchanged) computes the network trained, and the copy is recovered from a checkpoint's
    policy without loss (:meth:`load_state_dict`)."""

    def __init__(self, policy: Policy, lr: float, plan: FitPlan = FitPlan()):
        self.policy, self.plan = policy, plan
        if plan.native:
            self.net: nn.Module = policy.net
        else:
            self.net = copy.deepcopy(policy.net).to(dtype=PRECISIONS[plan.precision], device=plan.device)
            self._publish()
        self.optimizer = make_optimizer(self.net, lr)

    def fit(
        self,
        x: np.ndarray,
        u: np.ndarray,
        steps: int,
        batch: int,
        lr: float,
        lr_final: float,
        seed: int,
        loss: ProjectedLoss | None = None,
        weights: np.ndarray | None = None,
        threads: int | None = None,
        threads_at: Callable[[], int] | None = None,
    ) -> FitResult:
        """:func:`fit` under the plan: the same rows, steps and learning rates (``loss``: through
        the deployed projection, :class:`ProjectedLoss`; ``weights``: one per row; ``threads``:
        this fit's intra-op threads instead of the plan's, e.g. fewer while a background task
        holds a core; ``threads_at()``: the threads from then on, asked as the fit goes, e.g. the
        plan's once that task has ended). The thread count leaves the bits as they are (the
        rows' order, the kernels' reductions at these sizes: tests/test_fit_levers.py)."""
        threads = self.threads(threads)
        torch.set_num_threads(threads)
        try:
            pol = self.policy
            if self.plan.native:  # the policy's own float64 network, its inputs normalized inside it
                X = torch.as_tensor(x, dtype=torch.float64)
                net = pol.normalized if loss is None else loss.net(pol.normalized, pol)
            else:  # the plan's copy: inputs normalized in float64 once, before the cast
                X = (torch.as_tensor(x, dtype=torch.float64) - pol.x_mean) / pol.x_std
            Y = (torch.as_tensor(u, dtype=torch.float64) - pol.u_mean) / pol.u_std
            W = _weight_column(weights, X)
            XY = torch.cat([X, *([Y] if loss is None else loss.targets(Y)), *W], 1)
            if not self.plan.native:
                XY = XY.to(dtype=PRECISIONS[self.plan.precision], device=self.plan.device)
                net = self.net if loss is None else loss.net(self.net, pol, like=XY)
            res = _adam_steps(
                net,
                self.optimizer,
                XY,
                X.shape[1],
                steps,
                batch,
                lr,
                lr_final,
                seed,
                weighted=bool(W),
                threads_at=threads_at,
            )
            if not self.plan.native:
                self._publish()
            return res
        finally:
            torch.set_num_threads(1)  # rollouts and the rest of the process: one thread, as before

    def threads(self, requested: int | None = None) -> int:
        """The intra-op threads of a fit asked for ``requested`` (None: the plan's; at least 1)."""
        return self.plan.threads if requested is None else max(1, requested)

    def _publish(self) -> None:
        """The policy's weights := the trained copy's, widened to float64 (exact)."""
        with torch.no_grad():
            for dst, src in zip(self.policy.net.parameters(), self.net.parameters(), strict=True):
                dst.copy_(src.detach().to(device="cpu", dtype=torch.float64))

    def state_dict(self) -> dict:
        """A copy of Adam's state, its tensors on the CPU (a checkpoint loads on any machine)."""
        return _to_cpu(self.optimizer.state_dict())

    def load_state_dict(self, state: dict) -> None:
        """Adam's state from :meth:`state_dict`, after the policy's weights were loaded: the copy
        is set from them first (float64 → the plan's precision is exact for weights that were
        widened from it)."""
        if not self.plan.native:
            with torch.no_grad():
                for dst, src in zip(self.net.parameters(), self.policy.net.parameters(), strict=True):
                    dst.copy_(src.detach().to(device=dst.device, dtype=dst.dtype))
        self.optimizer.load_state_dict(state)


def _to_cpu(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.detach().to("cpu", copy=True)  # a copy: Adam updates its own state in place
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_cpu(v) for v in obj]
    return obj
