"""`agent preflight`: connect, read the autopilot's parameters, listen to the gas sensor,
judge both with `agent.safety.autopilot_params`. Reads only: no arming, no command, no
parameter written; the link's own message-rate requests are all it sends besides the
parameter reads."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

from agent.io.geo import Origin
from agent.safety import autopilot_params as ap
from agent.vehicle.link import LinkError


@dataclass
class Readiness:
    url: str
    autopilot: str | None = None
    n_params: int = 0
    home_en: tuple[float, float] | None = None  # local east/north m
    findings: list[ap.Finding] = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return bool(self.findings) and ap.ready(self.findings)

    def text(self) -> str:
        head = f"autopilot {self.autopilot or '?'} on {self.url}: {self.n_params} parameters read"
        if self.home_en is not None:
            head += f"; home at east {self.home_en[0]:.1f} m, north {self.home_en[1]:.1f} m"
        lines = [head, *map(str, self.findings)]
        blocking = [f for f in self.findings if f.blocking]
        lines.append("READY" if self.ready else
                     f"NOT READY: {len(blocking)} reason(s): "
                     + ", ".join(dict.fromkeys(f.check for f in blocking)))
        return "\n".join(lines)


async def check(cfg, link, url: str, listen_s: float = 10.0) -> Readiness:
    """Connect `link` (a MavsdkLink), read parameters, listen `listen_s` s of vehicle clock
    (wall: at most 3x that + 5 s) for the gas sensor; the findings. Closes the link."""
    r = Readiness(url)
    try:
        await link.connect(cfg.link.connect_timeout_s)
    except LinkError as e:
        r.findings.append(ap.Finding("link", True, f"{e}; check --url, the cable/radio and "
                                     "that the autopilot is powered"))
        return r
    try:
        r.autopilot = link.autopilot
        st = link.state()
        origin = Origin.of(cfg.site.origin)
        where = st.home or st.position
        if where is not None:
            e, n = origin.to_local(where.lat_deg, where.lon_deg)
            r.home_en = (float(e), float(n))
        listen = asyncio.ensure_future(_listen(link, cfg, listen_s))
        try:
            params = await link.read_params()
        except LinkError as e:
            params = {}
            r.findings.append(ap.Finding("parameters", True, str(e)))
        gas = await listen
        r.n_params = len(params)
        lim = ap.site_limits(cfg, r.home_en if r.home_en is not None else (0.0, 0.0))
        if params:
            if r.autopilot == "ARDUPILOT":
                r.findings += ap.check_ardupilot(params, lim)
            elif r.autopilot == "PX4":
                r.findings += ap.check_px4(params, lim)
            else:
                r.findings.append(ap.Finding("autopilot", True, f"{r.autopilot}: only "
                                             "ArduPilot and PX4 parameters are known"))
        if r.home_en is None:
            r.findings.append(ap.Finding("home", False, "no position yet: the fence was "
                                         "judged with home at the site origin"))
        s = cfg.sensor
        r.findings += ap.check_gas(gas, hover_s=cfg.flight.hover_s,
                                   min_valid_readings=cfg.flight.min_valid_readings,
                                   min_value=s.min_value, max_value=s.max_value,
                                   stuck_count=s.stuck_count)
    finally:
        await link.close()
    return r


async def _listen(link, cfg, listen_s: float) -> ap.GasSample:
    """The gas readings of `listen_s` s of vehicle clock (bounded in wall time)."""
    link.drain_gas()
    t0 = link.state().time_s
    wall_end = time.monotonic() + 3.0 * listen_s + 5.0
    times, values = [], []
    while time.monotonic() < wall_end:
        await asyncio.sleep(0.1)
        for g in link.drain_gas():
            times.append(g.t_s)
            values.append(g.value)
        now = link.state().time_s
        if t0 is None:
            t0 = now
        elif now is not None and now - t0 >= listen_s:
            break
    now = link.state().time_s
    listened = (now - t0) if (now is not None and t0 is not None) else 0.0
    others = {k: v for k, v in dict(link.named_values_seen).items() if k != cfg.sensor.name}
    return ap.GasSample(cfg.sensor.name, times, values, others, listened)
