"""The `pompy` truth plume: Farrell, Murlis, Long, Li & Carde (2002)'s puff model as
implemented by others (pompy 0.1.1, M. Graham, MIT; `pompy.models.PlumeModel` and
`WindModel`), wrapped with the reading interface of the harness's truths (t_s, advance_to,
step, sample, field, mass). It shares no code with the agent (agent.science) nor with our
own filament truth (`sim_harness.puff`): a plume model nobody here wrote (issue 20).

Frame: pompy's x = local east (m), y = local north (m), z = up (m, the source at z = 0);
wind (east, north) m/s the air moves TOWARD (pompy's convention too). Time (s) is the
harness's clock: the model starts at t0_s and steps by dt_s.

What the wrapper adds to pompy 0.1.1, and why:
  * `WindModel.velocity_at_pos` calls float() on the (1, 1) arrays scipy's
    RectBivariateSpline now returns (TypeError under numpy 2): `_WindModel` evaluates the
    same splines with `.ev` and returns floats.
  * `WindModel` reads the mean wind (u_av, v_av) only in its constructor: each step the
    corner means of its boundary condition are set to the scenario's mean wind at the step's
    midpoint time, so the field follows a changing mean wind; its interior then also
    relaxes toward that mean with time constant `relax_s` (pompy's interior only feels
    the boundary by advection-diffusion, tens of seconds behind a 90 deg turn).
    The corner noise (pompy's coloured noise, `noise_gain` etc.) is kept: the wind at the
    source differs from the mean wind the vehicle measures by ~0.3-0.7 m/s rms, up to
    ~3 m/s (`pompy_scale.source_wind_deviation` measures it). That difference is part of the test.
  * `max_num_puffs` (pompy default 1000, which stalls the release after ~100 s at 10
    puffs/s in our domain) is raised to 100000; `init_num_puffs` = 0, so the mass released
    is the rate times the time (within the Poisson draws of pompy's release).
  * Puffs wander vertically (pompy's `model_z_disp`); readings are taken at the sensor's
    height `sensor_height_m` above the source (default 0: the 2-D harness flies in the
    plume's plane, as the other truths assume).
  * Each puff carries mass q / puff_release_rate (q: the release rate, sensor units *
    m^2/s, as in the other truths); pompy's 3-D Gaussian puff concentration (per m^3) is
    multiplied by `scale` (m) to give sensor units. The default scale is POMPY_SCALE, the
    rule of issue 20 (readings 2-5 m from the source have the filament truth's 99th
    percentile), derived by `pompy_scale.derive_scale` (see its docstring;
    `tests/test_pompy_truth.py` re-derives it).
  * Open edges: pompy drops a puff that leaves its region (the site plus `margin_m`);
    `mass_left` counts what left.

Note pompy's centre-line relative dispersion is a white-noise VELOCITY of rms
`centre_rel_diff_scale` per axis held for one step: the puff centres random-walk with
diffusivity K = centre_rel_diff_scale^2 * dt_s / 2 (m^2/s), so dt_s is part of the model
(0.1 s here: K = 0.11 m^2/s at the default scale 1.5). pompy's puff radius^2 grows as
r^2 = puff_init_rad^2 + puff_spread_rate * age.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pompy import models, processors

from agent.science.fluid import Grid

WindFn = Callable[[float], tuple[float, float]]

#: readings = POMPY_SCALE * pompy's concentration (m): `pompy_scale.derive_scale()` with its
#: defaults, i.e. the 99th percentile of readings 2-5 m from the source equals the filament
#: truth's there (see `derive_scale`; tests/test_pompy_truth.py::test_scale_rule re-derives it)
POMPY_SCALE = 0.4003485


@dataclass(frozen=True)
class PompyParams:
    """Parameters of the pompy truth (pompy's names where it has them; SI units)."""

    centre_rel_diff_scale: float = 1.5  # rms of pompy's per-step dispersion velocity, m/s
    puff_release_rate: float = 10.0  # mean puffs released per second (Poisson), 1/s
    puff_init_rad: float = 0.3  # puff radius (std) at release, m
    puff_spread_rate: float = 0.02  # growth of the puff radius^2, m^2/s
    n_grid: int = 21  # wind grid points per axis (pompy's n_x = n_y)
    margin_m: float = 40.0  # wind/plume region = the site plus this margin on every side
    wind_k_m2ps: float = 20.0  # pompy's wind-field diffusivity k_x = k_y, m^2/s
    noise_gain: float = 2.0  # pompy's corner-noise gain (0: no wind-model noise)
    noise_damp: float = 0.1  # pompy's corner-noise damping ratio
    noise_bandwidth: float = 0.2  # pompy's corner-noise bandwidth, rad/s
    relax_s: float = 3.0  # interior relaxation toward the mean wind, s (inf: none)
    dt_s: float = 0.1  # model step, s (part of the model: see the module docstring)
    max_num_puffs: int = 100_000  # pompy's cap on live puffs
    model_z_disp: bool = True  # puffs wander vertically too (pompy's default)
    sensor_height_m: float = 0.0  # height of the readings above the source, m
    scale: float | None = None  # readings per pompy concentration, m (None: POMPY_SCALE)


class _WindModel(models.WindModel):
    """pompy's WindModel with velocity_at_pos returning floats under current scipy."""

    def velocity_at_pos(self, x, y):
        if not self._interp_set:
            self._set_interpolators()
        return np.array([float(self._interp_u.ev(x, y)), float(self._interp_v.ev(x, y))])

    def set_mean(self, u: float, v: float) -> None:
        """The mean wind (m/s) the boundary corners fluctuate about (pompy: u_av, v_av)."""
        self.u_av, self.v_av = float(u), float(v)
        self._corner_means[:] = np.array([u, v], dtype=float).repeat(4)


class _VectorPlumeModel(models.PlumeModel):
    """pompy's PlumeModel with its `update` vectorised over the puffs: the same arithmetic
    and the same random draws in the same order (one Poisson draw of the release, then one
    normal(size=vel_dim) per puff, old puffs first), the puffs held as an (n, 4) array
    (x, y, z, r^2) instead of a list of Puff objects. ~8x faster (0.025 against 0.21 s wall
    per simulated second with ~400 puffs); tests/test_pompy_truth.py
    checks it against pompy's own update, step by step, to rounding."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self._arr = np.array([tuple(p) for p in self.puffs], float).reshape(-1, 4)
        self.puffs = []  # unused: the array holds the puffs
        self.n_released = 0

    def update(self, dt):
        arr = self._arr
        if len(arr) < self.max_num_puffs:
            k = min(self.rng.poisson(self.puff_release_rate * dt),
                    self.max_num_puffs - len(arr))
            if k:
                arr = np.vstack([arr, np.tile(np.array(self._new_puff_params, float), (k, 1))])
                self.n_released += int(k)
        if len(arr):
            vel = np.zeros((len(arr), self._vel_dim))
            vel[:, 0] = self.wind_model._interp_u.ev(arr[:, 0], arr[:, 1])
            vel[:, 1] = self.wind_model._interp_v.ev(arr[:, 0], arr[:, 1])
            vel += self.rng.normal(size=(len(arr), self._vel_dim)) * self.centre_rel_diff_scale
            arr = arr.copy()
            arr[:, 0] += vel[:, 0] * dt
            arr[:, 1] += vel[:, 1] * dt
            if self.model_z_disp:
                arr[:, 2] += vel[:, 2] * dt
            arr[:, 3] += self.puff_spread_rate * dt
            r = self.sim_region
            arr = arr[(arr[:, 0] >= r.x_min) & (arr[:, 0] <= r.x_max)
                      & (arr[:, 1] >= r.y_min) & (arr[:, 1] <= r.y_max)]
        self._arr = arr

    @property
    def puff_array(self):
        return self._arr

    @property
    def n_puffs(self) -> int:
        return len(self._arr)


class PompyPlume:
    """pompy's plume and wind models with the reading interface of the harness's truths.

    east_range, north_range: the site (m); the model's region is the site plus
    `params.margin_m`. release_rate: sensor units * m^2/s. Seeded (numpy Generator).
    exact: step with pompy's own (per-puff, slow) PlumeModel.update instead of its
    vectorised equivalent (the same numbers; for the tests that check that)."""

    def __init__(self, east_range: Sequence[float], north_range: Sequence[float],
                 source_east_m: float, source_north_m: float, release_rate: float, *,
                 t0_s: float = 0.0, params: PompyParams | None = None, seed: int = 0,
                 cell_m: float = 1.0, exact: bool = False) -> None:
        p = params or PompyParams()
        if not (p.dt_s > 0 and p.puff_release_rate > 0 and p.puff_init_rad > 0
                and p.puff_spread_rate >= 0 and p.centre_rel_diff_scale >= 0
                and p.n_grid >= 3 and p.margin_m >= 0 and p.relax_s > 0):
            raise ValueError(f"bad pompy parameters: {p}")
        self.params = p
        self.scale = POMPY_SCALE if p.scale is None else float(p.scale)
        m = p.margin_m
        self.region = models.Rectangle(east_range[0] - m, east_range[1] + m,
                                       north_range[0] - m, north_range[1] + m)
        r = self.region
        self.grid = Grid(n_east=int(math.ceil(r.w / cell_m)), n_north=int(math.ceil(r.h / cell_m)),
                         cell_m=cell_m, west_m=r.x_min, south_m=r.y_min)
        self.source_east_m, self.source_north_m = float(source_east_m), float(source_north_m)
        self.release_rate = float(release_rate)
        self.t0_s, self.dt_s, self.n_steps = float(t0_s), float(p.dt_s), 0
        self._rng = np.random.default_rng(seed)
        self.wind_model = _WindModel(
            r, p.n_grid, p.n_grid, u_av=0.0, v_av=0.0, k_x=p.wind_k_m2ps, k_y=p.wind_k_m2ps,
            noise_gain=p.noise_gain, noise_damp=p.noise_damp,
            noise_bandwidth=p.noise_bandwidth, rng=self._rng)
        self._started = False
        self._exact = exact
        self.plume_model = (models.PlumeModel if exact else _VectorPlumeModel)(
            r, (self.source_east_m, self.source_north_m, 0.0), self.wind_model,
            model_z_disp=p.model_z_disp, centre_rel_diff_scale=p.centre_rel_diff_scale,
            puff_init_rad=p.puff_init_rad, puff_spread_rate=p.puff_spread_rate,
            puff_release_rate=p.puff_release_rate, init_num_puffs=0,
            max_num_puffs=p.max_num_puffs, rng=self._rng)
        #: mass of one puff, sensor units * m^2
        self.puff_mass = self.release_rate / p.puff_release_rate
        self._conc = processors.ConcentrationValueCalculator(self.puff_mass)
        self.n_released = 0  # puffs pompy released
        self._array: np.ndarray | None = None  # puff_array of the current step

    @property
    def t_s(self) -> float:
        """Current model time (s)."""
        return self.t0_s + self.n_steps * self.dt_s

    def step(self, wind_east_mps: float, wind_north_mps: float) -> None:
        """Advance one dt_s with the scenario's mean wind (m/s, toward) at its midpoint."""
        wm, dt = self.wind_model, self.dt_s
        wm.set_mean(wind_east_mps, wind_north_mps)
        if not self._started:  # start the field at the mean wind (pompy's constructor)
            wm._u[:] = wind_east_mps
            wm._v[:] = wind_north_mps
            self._started = True
        wm.update(dt)
        if math.isfinite(self.params.relax_s):
            a = 1.0 - math.exp(-dt / self.params.relax_s)
            wm._u_int += a * (float(wind_east_mps) - wm._u_int)
            wm._v_int += a * (float(wind_north_mps) - wm._v_int)
        if not self.wind_model._interp_set:
            self.wind_model._set_interpolators()
        if self._exact:
            puffs = self.plume_model.puffs
            n0 = len(puffs)
            self.plume_model.update(dt)  # appends new puffs to `puffs` in place, then filters
            self.n_released += len(puffs) - n0
        else:
            self.plume_model.update(dt)
            self.n_released = self.plume_model.n_released
        self._array = None
        self.n_steps += 1

    def advance_to(self, t_end_s: float, wind: WindFn) -> int:
        """Step while t + dt/2 <= t_end_s, the mean wind (m/s) at each step's midpoint time
        (s); returns the number of steps (the rule of the other truths)."""
        n, half = 0, 0.5 * self.dt_s
        while self.t_s + half <= t_end_s + 1e-9 * self.dt_s:
            we, wn = wind(self.t_s + half)
            self.step(float(we), float(wn))
            n += 1
        return n

    def puff_array(self) -> np.ndarray:
        """(n_puffs, 4): x east, y north, z up (m), r^2 (m^2) (pompy's puff_array)."""
        if self._array is None:
            pa = self.plume_model.puff_array
            self._array = pa.reshape(-1, 4) if pa.size else np.empty((0, 4))
        return self._array

    def sample(self, east_m, north_m, chunk: int = 2048) -> np.ndarray:
        """Readings (sensor units) at points (m) at the sensor's height, any broadcastable
        shape: scale * pompy's concentration; 0 outside the region."""
        e, n = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float))
        ef, nf = e.ravel(), n.ravel()
        out = np.zeros(ef.size)
        pa = self.puff_array()
        if len(pa):
            z = self.params.sensor_height_m
            for a in range(0, ef.size, chunk):
                out[a:a + chunk] = self._conc.calc_conc_list(pa, ef[a:a + chunk],
                                                             nf[a:a + chunk], z)
        r = self.region
        out[~((ef >= r.x_min) & (ef <= r.x_max) & (nf >= r.y_min) & (nf <= r.y_max))] = 0.0
        return self.scale * out.reshape(e.shape)

    def field(self) -> np.ndarray:
        """Readings at the grid's cell centres, (n_north, n_east)."""
        ee, nn = np.meshgrid(self.grid.east_centres(), self.grid.north_centres())
        return self.sample(ee, nn)

    def mass(self) -> float:
        """Mass carried by the live puffs (sensor units * m^2), whole puffs."""
        return self.n_puffs * self.puff_mass

    @property
    def n_puffs(self) -> int:
        """Live puffs."""
        pm = self.plume_model
        return len(pm.puffs) if self._exact else pm.n_puffs

    @property
    def mass_released(self) -> float:
        """Mass pompy has released so far (sensor units * m^2)."""
        return self.n_released * self.puff_mass

    @property
    def mass_left(self) -> float:
        """Mass carried out of the region by puffs pompy dropped (sensor units * m^2)."""
        return self.mass_released - self.mass()

    def wind_at(self, east_m: float, north_m: float) -> tuple[float, float]:
        """pompy's wind (m/s, toward) at a point now (the field the puffs move in)."""
        u, v = self.wind_model.velocity_at_pos(east_m, north_m)
        return float(u), float(v)


def params_from_text(text: str, base: PompyParams | None = None) -> PompyParams:
    """'centre_rel_diff_scale=0.5,noise_gain=1' -> PompyParams (the others from `base`,
    default PompyParams()); ValueError naming the bad key or value and the choices."""
    base = base or PompyParams()
    kinds = {f.name: type(getattr(base, f.name)) for f in dataclasses.fields(base)}
    kinds["scale"] = float
    kw: dict = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, eq, val = part.partition("=")
        key = key.strip()
        if not eq or key not in kinds:
            raise ValueError(f"--pompy {part!r}: expected KEY=VALUE with KEY one of "
                             f"{', '.join(kinds)}")
        try:
            kw[key] = (val.strip().lower() in ("1", "true", "yes") if kinds[key] is bool
                       else kinds[key](val))
        except ValueError:
            raise ValueError(f"--pompy {part!r}: {val!r} is not a {kinds[key].__name__}"
                             ) from None
    return dataclasses.replace(base, **kw)
