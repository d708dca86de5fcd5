"""A filament (puff) ground-truth plume, after Farrell, Murlis, Long, Li & Carde (2002),
"Filament-based atmospheric dispersion model to achieve short time-scale structure of odor
plumes", Environmental Fluid Mechanics 2:143-169; in 2-D and with the units of
`agent.science.fluid`. A truth model that shares no code with the agent's Eulerian model.

Frame: local east/north metres; wind (east, north) m/s the air moves TOWARD. Concentration
in sensor units above ambient; a source of rate q (sensor units * m^2/s) releases mass q*dt
per step of dt = 1/puff_rate_hz (s), as one puff.

Per step, in this order (wind W evaluated at the step's midpoint time, as in `agent.science.fluid`):
  1. meander: amplitudes of the random velocity modes relax as an Ornstein-Uhlenbeck
     process, A := rho*A + s*sqrt(1 - rho^2)*N(0, 1), rho = exp(-dt/T) (first-order
     low-pass filtered white noise, rms s, correlation time T = meander_time_s);
  2. every puff moves by (W + u_m(x_p)) dt plus a random walk sqrt(2 K dt) N(0, 1) per axis
     (K = walk_m2ps: small-scale relative dispersion of the filaments);
  3. the meander pattern is carried by the mean wind (frozen turbulence: its phase origin
     moves by W dt), puffs age by dt;
  4. emit one puff of mass q*dt at source + W dt/2 with age dt/2 (the release of the step,
     at its centroid), unless t >= stop_s. With release_interval_s > 0 (intermittent
     release) the steps' mass accumulates instead and is let go as one puff at random
     times, the gaps exponential with mean release_interval_s (a Poisson process; the
     mean release rate stays q, but the plume arrives in bursts);
  5. drop puffs whose centre has left the domain (open edges: gas leaves for good).
The meander velocity u_m(x) = sum_k A_k(t) (n_k, -e_k)/|kappa| cos(kappa_k . (x - X(t)) +
phi_k), X(t) = the integral of W, with n_modes wave vectors of magnitude 2 pi / L (L =
meander_length_m) in perpendicular pairs at random angles, random phases: divergence free,
rms meander_mps per component at a point (averaged over the phases), spatially correlated
over ~L. A puff of age tau is a 2-D Gaussian of per-axis variance
    sigma^2(tau) = sigma0^2 + 2 D tau        (D = growth_m2ps: growth of the filament),
so c(x) = sum_p m_p / (2 pi sigma_p^2) exp(-|x - x_p|^2 / (2 sigma_p^2)) and every puff holds
exactly its mass. Without meander, puffs released together spread about the point the
wind carries them to (their expected centroid, which so moves with W) with per-axis variance
2 K (tau - dt/2) of the centres (the walk starts the step after the release), and their
concentration with sigma^2(tau) + 2 K (tau - dt/2).
Seeded numpy Generator; vectorised over puffs and points.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agent.science.fluid import Grid

WindFn = Callable[[float], tuple[float, float]]


class FilamentPlume:
    """Puff plume with the reading interface of `agent.science.fluid`'s simulators (t_s,
    advance_to, step, sample, field, mass). Positions (m), times (s), rates per second."""

    def __init__(
        self, grid: Grid, source_east_m: float, source_north_m: float, release_rate: float,
        *, t0_s: float = 0.0, puff_rate_hz: float = 4.0, sigma0_m: float = 0.5,
        growth_m2ps: float = 1.0, walk_m2ps: float = 0.3, meander_mps: float = 0.3,
        meander_time_s: float = 20.0, meander_length_m: float = 50.0, n_modes: int = 16,
        stop_s: float = math.inf, release_interval_s: float = 0.0, seed: int = 0,
    ) -> None:
        if not (puff_rate_hz > 0 and sigma0_m > 0 and growth_m2ps >= 0 and walk_m2ps >= 0
                and meander_mps >= 0 and meander_time_s > 0 and meander_length_m > 0
                and release_interval_s >= 0):
            raise ValueError("bad filament parameters")
        if n_modes < 2 or n_modes % 2:
            raise ValueError("n_modes must be an even number >= 2")
        self.grid = grid
        self.source_east_m, self.source_north_m = float(source_east_m), float(source_north_m)
        self.release_rate = float(release_rate)
        self.t0_s, self.dt_s = float(t0_s), 1.0 / float(puff_rate_hz)
        self.sigma0_m, self.growth_m2ps, self.walk_m2ps = (
            float(sigma0_m), float(growth_m2ps), float(walk_m2ps))
        self.meander_mps, self.meander_time_s = float(meander_mps), float(meander_time_s)
        self.meander_length_m, self.stop_s, self.seed = (
            float(meander_length_m), float(stop_s), int(seed))
        self.n_steps = 0
        self._rng = np.random.default_rng(seed)
        self.release_interval_s = float(release_interval_s)
        self._pending = 0.0  # mass released since the last puff (intermittent release)
        self._next_release_s = self.t0_s + (
            self._rng.exponential(self.release_interval_s) if self.release_interval_s > 0
            else 0.0)
        half = n_modes // 2
        theta = self._rng.uniform(0.0, math.pi, half)
        theta = np.concatenate([theta, theta + math.pi / 2])  # perpendicular pairs
        kmag = 2 * math.pi / self.meander_length_m
        self._kappa = kmag * np.stack([np.cos(theta), np.sin(theta)], axis=1)  # (K, 2) 1/m
        self._dir = np.stack([np.sin(theta), -np.cos(theta)], axis=1)  # (n_k, -e_k)/|kappa|
        self._phase = self._rng.uniform(0.0, 2 * math.pi, n_modes)
        self._amp_rms = 2.0 * self.meander_mps / math.sqrt(n_modes)
        self._amp = self._amp_rms * self._rng.standard_normal(n_modes)  # stationary start
        self._origin = np.zeros(2)  # X(t): the meander pattern's displacement (m)
        self.east = np.empty(0)  # puff centres (m)
        self.north = np.empty(0)
        self.age_s = np.empty(0)
        self.puff_mass = np.empty(0)  # sensor units * m^2

    @property
    def t_s(self) -> float:
        """Current model time (s)."""
        return self.t0_s + self.n_steps * self.dt_s

    @property
    def sigma_m(self) -> np.ndarray:
        """Per-axis standard deviation of each puff (m): sqrt(sigma0^2 + 2 D age)."""
        return np.sqrt(self.sigma0_m**2 + 2.0 * self.growth_m2ps * self.age_s)

    def meander(self, east_m, north_m) -> tuple[np.ndarray, np.ndarray]:
        """Meander velocity u_m (east, north) (m/s) at points (m), now."""
        e, n = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float))
        if self.meander_mps == 0.0:
            return np.zeros(e.shape), np.zeros(e.shape)
        arg = (np.multiply.outer(e - self._origin[0], self._kappa[:, 0])
               + np.multiply.outer(n - self._origin[1], self._kappa[:, 1]) + self._phase)
        w = np.cos(arg) * self._amp  # (..., K)
        return w @ self._dir[:, 0], w @ self._dir[:, 1]

    def step(self, wind_east_mps: float, wind_north_mps: float) -> None:
        """Advance one dt with mean wind W = (east, north) (m/s, toward)."""
        dt, rng = self.dt_s, self._rng
        we, wn = float(wind_east_mps), float(wind_north_mps)
        if self.meander_mps > 0:
            rho = math.exp(-dt / self.meander_time_s)
            self._amp = rho * self._amp + self._amp_rms * math.sqrt(1 - rho * rho) * (
                rng.standard_normal(self._amp.size))
        n = self.east.size
        if n:
            ue, un = self.meander(self.east, self.north)
            walk = math.sqrt(2.0 * self.walk_m2ps * dt) * rng.standard_normal((2, n))
            self.east = self.east + (we + ue) * dt + walk[0]
            self.north = self.north + (wn + un) * dt + walk[1]
            self.age_s = self.age_s + dt
        self._origin += (we * dt, wn * dt)
        if self.t_s < self.stop_s and self.release_rate != 0.0:
            self._pending += self.release_rate * dt
            if self.release_interval_s <= 0 or self.t_s + dt >= self._next_release_s:
                self.east = np.append(self.east, self.source_east_m + 0.5 * we * dt)
                self.north = np.append(self.north, self.source_north_m + 0.5 * wn * dt)
                self.age_s = np.append(self.age_s, 0.5 * dt)
                self.puff_mass = np.append(self.puff_mass, self._pending)
                self._pending = 0.0
                if self.release_interval_s > 0:
                    self._next_release_s += rng.exponential(self.release_interval_s)
        keep = self.grid.contains(self.east, self.north)
        if not keep.all():
            self.east, self.north = self.east[keep], self.north[keep]
            self.age_s, self.puff_mass = self.age_s[keep], self.puff_mass[keep]
        self.n_steps += 1

    def advance_to(self, t_end_s: float, wind: WindFn) -> int:
        """Step while t + dt/2 <= t_end_s, the wind (m/s) at each step's midpoint time (s);
        returns the number of steps (the rule of `agent.science.fluid`'s simulators)."""
        n, half = 0, 0.5 * self.dt_s
        while self.t_s + half <= t_end_s + 1e-9 * self.dt_s:
            we, wn = wind(self.t_s + half)
            self.step(float(we), float(wn))
            n += 1
        return n

    def sample(self, east_m, north_m, chunk: int = 4096) -> np.ndarray:
        """Concentration at points (m), any (broadcastable) shape; 0 outside the domain."""
        e, n = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float))
        ef, nf = e.ravel(), n.ravel()
        out = np.zeros(ef.size)
        if self.east.size:
            s2 = self.sigma_m**2
            amp = self.puff_mass / (2 * math.pi * s2)
            for a in range(0, ef.size, chunk):
                de = ef[a:a + chunk, None] - self.east
                dn = nf[a:a + chunk, None] - self.north
                out[a:a + chunk] = np.exp(-(de * de + dn * dn) / (2 * s2)) @ amp
        out[~self.grid.contains(ef, nf)] = 0.0
        return out.reshape(e.shape)

    def field(self) -> np.ndarray:
        """Concentration at the grid's cell centres, (n_north, n_east)."""
        ee, nn = np.meshgrid(self.grid.east_centres(), self.grid.north_centres())
        return self.sample(ee, nn)

    def mass(self) -> float:
        """Mass carried by the puffs in the domain (sensor units * m^2); each whole puff
        counts, including its tails beyond the edge."""
        return float(self.puff_mass.sum())
