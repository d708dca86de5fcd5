"""The vehicle side of a mission, apart from the loop in `agent.mission`.

- `interrupts`: the control-flow signals that leave the loop (`MissionEnd`) or interrupt a
  leg or hover (`LinkDown`, `Disturbance`);
- `cockpit`: the link as the loop sees it: one state snapshot per poll for every check and
  command, commands with retries, one `poll` for every wait (its ticks routed by the
  mission), a lost link, the one place a goto is sent;
- `state`: `MissionState`, the mission's counters and plan, checkpointed as one object;
- `startup`: connect, wait for a healthy vehicle, the checks before arming;
- `calibration`: the start-of-mission wind calibration pattern;
- `faults`: a vehicle outside the fence or whose position jumped;
- `resume`: the checkpoint, resuming a mission after an agent restart, replaying its log;
- `ending`: the end action, disarming on the ground, result.json and the other outputs.
"""
