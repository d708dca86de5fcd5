# The default site with the filament model on (issue 20; docs/DESIGN.md, "Where the plume
# comes as filaments"): where the plume's hits come in runs under 2 s, the hits and misses
# place the leak, the meander's direction bias marginalised per window (five
# simulations instead of one), looks of 10 s, and a look's chance to meet a candidate's
# filaments scaled by a ring about it (docs/DESIGN.md, "Where a thin plume is met"). In
# flight, before the detection: the readings on the legs are scored, the cast counts the
# looks that met the plume as met, and a hover that met it sends the next hover 8 m upwind
# (docs/DESIGN.md, "Legs and a surge"). Up to 30 hovers after the start waypoints: a
# thin plume is met late (docs/DESIGN.md, "Hovers to meet a thin plume").
# Otherwise configs/site_default.yaml: an 80 m x 80 m search area. Every key is optional:
# `agent config` writes the keys a crew sets for a site, `agent config --all` every key
# with its default and meaning. Positions: local east/north metres about site.origin.
site:
  origin: {lat: 55.9445, lon: -3.1892}   # WGS84 degrees of local (0, 0)
  east_m: [0, 80]                         # search area [min, max], local metres
  north_m: [0, 80]
sensor:
  name: CO2            # NAMED_VALUE_FLOAT name of the gas reading
  source: mavlink      # or serial:///dev/ttyUSB0:9600 (a sensor on this computer)
  ambient: auto        # background, sensor units, or auto (a low quantile of the readings)
  noise_floor: 2.0     # additive noise, sensor units (1 sigma)
  response: {rise_s: 0, decay_s: 0}   # the sensor's lag, s (0: an ideal sensor)
flight:
  altitude_m: 4.0      # above home, m (inside fence.min_alt_m .. max_alt_m)
  speed_mps: 4.0       # cruise, m/s
  hover_s: 15          # at each waypoint, s
  start_waypoints: [[20, 20], [60, 20], [60, 60], [20, 60]]   # a first look, local metres
  max_flight_s: 900    # flight-time budget, s (vehicle clock)
  end_action: land     # land, rtl or hold
  # tuning (agent config --all)
  max_iterations: 30   # most hovers after the start waypoints (~11 of the 15 min budget)
  transit_readings: true   # score the readings taken on the legs too
  surge_m: 8.0         # a hover that met the plume: the next this far upwind, m
fence:
  margin_m: 10         # geofence = search area grown by this, m
  min_alt_m: 2         # altitude band above home, m
  max_alt_m: 30
link:
  url: udpin://127.0.0.1:14540   # MAVLink: udpin://HOST:PORT, tcpout://HOST:PORT, serial://DEV:BAUD
model:
  encounter: filaments
  meander_sd_deg: 20.0
  encounter_time_s: 10.0
  encounter_near_m: 15.0   # rarely met within ~15 m of its source (a thin line there)
  encounter_far_m: 20.0    # and too dilute to read far downwind
  encounter_weigh_windows: false   # a window counts its looks alone (a leg's hit: one look)
