# The pompy truth (issue 20): the default scenario's leak, wind and sensor, with the truth
# plume of the public pompy package (Farrell et al. 2002 puffs and wind field, code nobody
# here wrote; sim_harness.truth.pompy_plume): thin, meandering, intermittent, its wind at
# the source ~0.3-0.7 m/s rms off the mean wind the vehicle measures.
#   sim-harness sitl --scenario configs/scenario_pompy.yaml --config configs/site_default.yaml
name: pompy
seed: 1
source: {east_m: 57.0, north_m: 38.0, release_rate: 500.0}   # release: ppm * m^2/s
wind:
  kind: variable          # none | constant | variable
  speed_mps: 2.5
  toward_deg: 270.0       # where the air moves TOWARD, deg clockwise from north (270 = west)
  spread_deg: 90.0
  redraw_s: 30.0
sensor: {ambient: 420.0, noise_fraction: 0.1, noise_floor: 2.0, rate_hz: 2.0}
plume:
  kind: pompy
  pompy:                  # sim_harness.truth.pompy_plume.PompyParams (these are its defaults)
    centre_rel_diff_scale: 1.5   # pompy's dispersion velocity rms, m/s (K = s^2 dt / 2)
    puff_release_rate: 10.0      # puffs/s
    puff_init_rad: 0.3           # m
    puff_spread_rate: 0.02       # m^2/s, growth of the puff radius^2
    n_grid: 21                   # wind grid points per axis over the site + margin
    margin_m: 40.0
    noise_gain: 2.0              # pompy's wind-model (corner) noise; 0 = none
    relax_s: 3.0                 # the wind field's interior relaxes to the mean wind, s
    sensor_height_m: 0.0         # readings this high above the source
vehicle: {flavour: px4, east_m: 10.0, north_m: 10.0, speedup: 10.0, battery_mah: 10000.0}
