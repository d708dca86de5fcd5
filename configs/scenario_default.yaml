# Default SITL scenario: a hidden CO2 leak in the 80 m x 80 m site of site_default.yaml,
# variable wind as in the paper (direction redrawn within +-90 deg every 30 s), the vehicle
# starting off the plume. The agent never sees this file; the truth is written to the run
# directory only at the end.
name: default
seed: 1
source: {east_m: 57.0, north_m: 38.0, release_rate: 500.0}   # release: ppm * m^2/s
wind:
  kind: variable          # none | constant | variable
  speed_mps: 2.5
  toward_deg: 270.0       # where the air moves TOWARD, deg clockwise from north (270 = west)
  spread_deg: 90.0
  redraw_s: 30.0
sensor: {ambient: 420.0, noise_fraction: 0.1, noise_floor: 2.0, rate_hz: 2.0}
# a lagged (MOX-like) sensor: add response_rise_s: 3.0, response_decay_s: 16.0 to sensor
# (s; sampled along the path at response_rate_hz, 10), and tell the agent with its
# site.yaml's sensor: {response: {rise_s: 3.0, decay_s: 16.0}}
plume:                    # the truth: full velocity step with small-scale turbulence
  cell_m: 1.0
  diffusivity_m2ps: 1.0
  turbulence_mps: 0.3
  turbulence_length_m: 8.0
  turbulence_time_s: 5.0
# a 10 Ah pack (~20 min; SITL's default 3300 mAh is at ~25% after ~5 min)
vehicle: {flavour: px4, east_m: 10.0, north_m: 10.0, speedup: 10.0, battery_mah: 10000.0}
