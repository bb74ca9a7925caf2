"""Times a public Python MPPI library against `wayfaster bench mppi` on the same problem.

Usage: python models/scripts/mppi_compare.py [--wayfaster target/release/wayfaster]
           [--samples 2000] [--steps 56] [--threads 2] [--iterations 100]

The library is `pytorch_mppi` (PyPI `pytorch-mppi`, pinned in models/requirements.txt), run on
the CPU, timed with one torch thread and with `--threads` torch threads; the faster counts (on a
loaded machine torch's OpenMP threads can wait milliseconds per operation for each other, which
is no fault of the library). The problem is the one `bench mppi` solves:
- the same 100 × 100 map of μ and ν (0.1 m cells, x from −2 to 8 m, y from −5 to 5 m) with the
  same obstacle and slow patch, filtered by the same 3 × 3 minimum kernel (edges clamped);
- the same dynamics, eq. (1) of the paper: x += μ·v·cos θ·Δt, y += μ·v·sin θ·Δt, θ += ν·ω·Δt,
  with μ, ν read bilinearly from the map at the state, Δt = 0.1 s;
- the same samples and horizon, noise σ_v = 0.3 m/s and σ_ω = 1 rad/s, and limits
  v ∈ [0, 1] m/s, ω ∈ [−1.5, 1.5] rad/s;
- the same cost terms and weights: position (1.0) and heading (0.05) tracking of a straight
  reference at 0.7 m/s, speed (0.5) and turn-rate (0.1) tracking, −6·μ − 1·ν traction rewards,
  the terminal position (4.0), and the footprint as a collision cost (1000) when the nearest
  obstacle (μ < 0.15 before the kernel) is closer than 0.3 m radius + one cell diagonal +
  0.05 m.
What the library does differently is its own: white noise drawn per call instead of our
coloured pools, its own temperature, no acceleration limits and no top-K display paths. Those
make its call cheaper, not dearer, so the ratio does not flatter us.

Both run in this one process's run, one after the other, on the same machine. The last line
printed is a JSON summary with both medians and the ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from pytorch_mppi import MPPI

ROOT = Path(__file__).resolve().parents[2]
X_MIN, Y_MIN, CELL, N = -2.0, -5.0, 0.1, 100
DT = 0.1


def bench_map() -> tuple[np.ndarray, np.ndarray]:
    """μ and ν of `bench mppi`'s map, indexed [iy, ix]."""
    c = X_MIN + CELL * (np.arange(N) + 0.5)
    yc = Y_MIN + CELL * (np.arange(N) + 0.5)
    x, y = np.meshgrid(c, yc)
    mu = 0.75 + 0.25 * np.sin(0.9 * x) * np.cos(0.6 * y)
    mu[(np.abs(x - 3.0) < 0.3) & (np.abs(y - 0.5) < 1.0)] = 0.0
    mu[(np.abs(x - 5.0) < 0.8) & (y < -1.0)] = 0.4
    return mu.astype(np.float32), (0.9 * mu).astype(np.float32)


def min_filter3(a: np.ndarray) -> np.ndarray:
    """The 3 × 3 window minimum with the edges clamped."""
    p = np.pad(a, 1, mode="edge")
    return np.min([p[i : i + N, j : j + N] for i in range(3) for j in range(3)], axis=0)


def distances_m(obstacle: np.ndarray) -> np.ndarray:
    """Each cell centre's distance to the nearest obstacle cell centre (brute force)."""
    iy, ix = np.nonzero(obstacle)
    jy, jx = np.mgrid[0:N, 0:N]
    if len(ix) == 0:
        return np.full((N, N), np.inf, dtype=np.float32)
    d2 = (jx[..., None] - ix) ** 2 + (jy[..., None] - iy) ** 2
    return (np.sqrt(d2.min(axis=-1)) * CELL).astype(np.float32)


def cell_coeffs(a: np.ndarray) -> np.ndarray:
    """Each cell's bilinear polynomial `a + b·fx + c·fy + d·fx·fy` (neighbours clamped at the
    edges), one row of four per cell."""
    p = np.pad(a, ((0, 1), (0, 1)), mode="edge")
    q00, q10, q01, q11 = p[:-1, :-1], p[:-1, 1:], p[1:, :-1], p[1:, 1:]
    return np.stack([q00, q10 - q00, q01 - q00, q11 - q01 - q10 + q00], axis=-1).reshape(-1, 4)


class Problem:
    """The map, the reference and the costs, as torch tensors."""

    def __init__(self, steps: int) -> None:
        mu, nu = bench_map()
        obstacle = mu < 0.15
        self.dist = torch.from_numpy(distances_m(obstacle)).reshape(-1)
        self.coeffs = torch.from_numpy(
            np.concatenate([cell_coeffs(min_filter3(mu)), cell_coeffs(min_filter3(nu))], axis=1)
        )
        self._last: tuple | None = None
        self.floor_m = 0.3 + math.hypot(CELL, CELL) + 0.05
        t = torch.arange(1, steps + 1, dtype=torch.float32)
        self.ref_x = 0.7 * DT * t
        self.steps = steps

    def traction(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Bilinear μ, ν at ego points; 0 off the map. One gather of each cell's eight
        coefficients, as the Rust side does."""
        u = ((x - X_MIN) / CELL - 0.5).clamp_(0, N - 1)
        v = ((y - Y_MIN) / CELL - 0.5).clamp_(0, N - 1)
        inside = (x >= X_MIN) & (x <= X_MIN + N * CELL) & (y >= Y_MIN) & (y <= Y_MIN + N * CELL)
        i0, j0 = u.floor(), v.floor()
        fx, fy = u - i0, v - j0
        q = self.coeffs[(j0 * N + i0).long()]
        w = torch.stack((torch.ones_like(fx), fx, fy, fx * fy), dim=1)
        mn = torch.einsum("kcj,kj->kc", q.view(-1, 2, 4), w) * inside.unsqueeze(1)
        return mn[:, 0], mn[:, 1]

    def traction_of(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[`traction`] of a state batch, remembered for the same state tensor."""
        if self._last is not None and self._last[0] is state:
            return self._last[1]
        mn = self.traction(state[:, 0], state[:, 1])
        self._last = (state, mn)
        return mn

    def distance(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The nearest cell's distance to an obstacle; infinite off the map."""
        ix = ((x - X_MIN) / CELL).floor().long()
        iy = ((y - Y_MIN) / CELL).floor().long()
        inside = (ix >= 0) & (ix < N) & (iy >= 0) & (iy < N)
        d = self.dist[(iy.clamp(0, N - 1) * N + ix.clamp(0, N - 1))]
        return torch.where(inside, d, torch.full_like(d, float("inf")))

    def dynamics(self, state: torch.Tensor, action: torch.Tensor, t: int) -> torch.Tensor:
        x, y, yaw = state[:, 0], state[:, 1], state[:, 2]
        mu, nu = self.traction_of(state)
        v, w = action[:, 0], action[:, 1]
        return torch.stack(
            (x + mu * v * torch.cos(yaw) * DT, y + mu * v * torch.sin(yaw) * DT, yaw + nu * w * DT),
            dim=1,
        )

    def running_cost(self, state: torch.Tensor, action: torch.Tensor, t: int) -> torch.Tensor:
        x, y, yaw = state[:, 0], state[:, 1], state[:, 2]
        t = min(int(t), self.steps - 1)
        dx, dy = x - self.ref_x[t], y
        dyaw = torch.remainder(yaw + math.pi, 2 * math.pi) - math.pi
        mu, nu = self.traction_of(state)
        hit = (self.distance(x, y) < self.floor_m).float()
        v, w = action[:, 0], action[:, 1]
        return (
            1.0 * (dx * dx + dy * dy)
            + 0.05 * dyaw * dyaw
            + 0.5 * (v - 0.7) ** 2
            + 0.1 * w * w
            - 6.0 * mu
            - 1.0 * nu
            + 1000.0 * hit / self.steps
        )

    def terminal_cost(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        last = states[..., -1, :]
        dx, dy = last[..., 0] - self.ref_x[-1], last[..., 1]
        return 4.0 * (dx * dx + dy * dy)


def time_pytorch_mppi(samples: int, steps: int, threads: int, iterations: int) -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    problem = Problem(steps)
    ctrl = MPPI(
        problem.dynamics,
        problem.running_cost,
        3,
        torch.diag(torch.tensor([0.3**2, 1.0**2])),
        num_samples=samples,
        horizon=steps,
        device="cpu",
        terminal_state_cost=problem.terminal_cost,
        lambda_=1.0,
        u_min=torch.tensor([0.0, -1.5]),
        u_max=torch.tensor([1.0, 1.5]),
        step_dependent_dynamics=True,
    )
    state = torch.zeros(3)
    times = []
    with torch.inference_mode():
        for i in range(5 + iterations):
            t0 = time.perf_counter()
            ctrl.command(state)
            if i >= 5:
                times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def time_wayfaster(binary: Path, samples: int, steps: int, threads: int) -> dict:
    cmd = [str(binary), "bench", "mppi", "--samples", str(samples), "--steps", str(steps),
           "--threads", str(threads)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    print(out.strip().splitlines()[0])
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--wayfaster", type=Path, default=ROOT / "target/release/wayfaster")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=56)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=100)
    args = ap.parse_args()
    if not args.wayfaster.exists():
        print(f"{args.wayfaster} is missing: run `cargo build --release -p server`", file=sys.stderr)
        return 2
    load = os.getloadavg()[0]
    ours = time_wayfaster(args.wayfaster, args.samples, args.steps, args.threads)
    per_threads = {
        n: time_pytorch_mppi(args.samples, args.steps, n, args.iterations)
        for n in sorted({1, args.threads})
    }
    torch_threads = min(per_threads, key=per_threads.get)
    theirs_ms = per_threads[torch_threads]
    ratio = theirs_ms / ours["median_ms"]
    for n, ms in per_threads.items():
        print(f"pytorch_mppi on {n} torch thread(s): median {ms:.2f} ms")
    print(
        f"pytorch_mppi {args.samples}×{args.steps} on {torch_threads} torch thread(s): median "
        f"{theirs_ms:.2f} ms; wayfaster {ours['median_ms']:.3f} ms; {ratio:.1f}× "
        f"(load average {load:.2f} at the start)"
    )
    print(json.dumps({
        "bench": "mppi_compare", "samples": args.samples, "steps": args.steps,
        "threads": args.threads, "torch_threads": torch_threads,
        "pytorch_mppi_median_ms": theirs_ms,
        "wayfaster_median_ms": ours["median_ms"], "ratio": ratio, "load_average": load,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
