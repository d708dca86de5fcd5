# Scenario of the real ArduCopter SITL tier (sim_harness.real_sitl): the default leak and
# the paper's variable wind (2.5 m/s, direction redrawn within +-90 deg of west every 30 s);
# SITL's SIM_WIND follows the same wind (SIM_WIND_DIR set as it changes), so the vehicle's
# tilt and the truth plume agree. The vehicle takes off at (10, 10). The leak sits off the
# corners of the model's 1 m cells, so the truth has one cell (is it in the 95% region?).
name: ardupilot
seed: 1
source: {east_m: 57.3, north_m: 38.6, release_rate: 500.0}   # release: ppm * m^2/s
wind:
  kind: variable          # none | constant | variable
  speed_mps: 2.5
  toward_deg: 270.0       # where the air moves TOWARD, deg clockwise from north
  spread_deg: 90.0
  redraw_s: 30.0
sensor: {ambient: 420.0, noise_fraction: 0.1, noise_floor: 2.0, rate_hz: 2.0}
plume:
  cell_m: 2.0             # truth grid: 8x cheaper than 1 m, so it keeps up with SITL at --speedup 5 on a loaded machine
  diffusivity_m2ps: 1.0
  turbulence_mps: 0.3
  turbulence_length_m: 8.0
  turbulence_time_s: 5.0
  spinup_s: 240.0         # the leak started 240 s before SITL boots
vehicle: {flavour: ardupilot, east_m: 10.0, north_m: 10.0, home_alt_amsl_m: 50.0}
