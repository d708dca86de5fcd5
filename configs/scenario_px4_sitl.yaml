# PX4 SITL scenario: PX4's SIH has no wind model, so the truth has none either (the plume
# spreads by diffusion and turbulence only). The gas comes from this plume, sent by the
# ground process of sim_harness.real_sitl.px4; the agent never sees this file.
name: px4_sitl
seed: 1
source: {east_m: 52.0, north_m: 44.0, release_rate: 500.0}   # release: ppm * m^2/s
wind: {kind: none, speed_mps: 0.0}
sensor: {ambient: 420.0, noise_fraction: 0.1, noise_floor: 2.0, rate_hz: 2.0}
plume:
  cell_m: 1.0
  diffusivity_m2ps: 1.0
  turbulence_mps: 0.3
  turbulence_length_m: 8.0
  turbulence_time_s: 5.0
vehicle: {flavour: px4, east_m: 0.0, north_m: 0.0, speedup: 1.0}
