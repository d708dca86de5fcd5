"""A scripted MAVLink quadrotor (PX4 or ArduCopter flavour) for loopback tests and sims.

Modules: ``protocol`` (ScriptedVehicle: MAVLink I/O, threads, command dispatch), ``autopilot``
(FlightController: modes, commands, failsafes, one physics step, driven by vehicle time),
``modes`` (the two autopilots' mode tables), ``dynamics`` (point-mass quad, position
controller, airframe drag model for the attitude; shared with ``sim_harness.inprocess``),
``battery``, ``gas`` (the sensor), ``faults``, ``telemetry`` (streams and messages),
``params``, ``config`` (VehicleConfig, TruthState, Environment).

Frames: the truth state is kept in the *site* frame (east/north metres about
``VehicleConfig.origin``) plus ``up`` metres above home altitude. LOCAL_POSITION_NED is
reported about the start position (the EKF origin). Attitude is aerospace ZYX (roll, pitch,
yaw) with the body z axis along minus the thrust direction, plus a roll bias (+0.15 deg)
and seeded Gaussian noise.
"""

from .autopilot import FlightController
from .battery import Battery, BatterySpec
from .dynamics import Airframe, Limits, PointMassQuad
from .fault_schedule import Fault, FaultSchedule
from .mode_tables import APM_MODES, PX4_MODES
from .protocol import ScriptedVehicle
from .spec import ConstantWindBlobEnv, Environment, TruthState, VehicleConfig
from .telemetry import DEFAULT_RATES_HZ, STREAMABLE

__all__ = ["APM_MODES", "DEFAULT_RATES_HZ", "PX4_MODES", "STREAMABLE", "Airframe", "Battery",
           "BatterySpec", "ConstantWindBlobEnv", "Environment", "Fault", "FaultSchedule",
           "FlightController", "Limits", "PointMassQuad", "ScriptedVehicle", "TruthState",
           "VehicleConfig", "main"]


def main(argv=None) -> int:
    from .__main__ import main as _main

    return _main(argv)
