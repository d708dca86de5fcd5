# Default site for `make sitl`: an 80 m x 80 m search area. Every key is optional;
# `agent config` lists them all with their defaults and meaning.
site:
  origin: {lat: 55.9445, lon: -3.1892}   # WGS84 of local (0, 0)
  east_m: [0, 80]                         # search area, local metres
  north_m: [0, 80]
sensor:
  name: CO2            # NAMED_VALUE_FLOAT name
  units: ppm
  ambient: auto        # or a number, e.g. 420
  noise_fraction: 0.1
  noise_floor: 2.0
model:
  cell_m: 1.0
  candidate_spacing_m: 1.0
  diffusivity_m2ps: 1.5
flight:
  altitude_m: 4.0
  hover_s: 15
  speed_mps: 4.0
  start_waypoints: [[20, 20], [60, 20], [60, 60], [20, 60]]   # a first look at the site
  planner: info
  max_leg_m: 40
  end_action: land
  max_iterations: 15
fence:
  margin_m: 10
  min_alt_m: 2
  max_alt_m: 30
link:
  url: udpin://127.0.0.1:14540
