"""A PX4-faithful MAVLink 2 endpoint in front of the simulated vehicle (the SITL stand-in).

MAVSDK (or any MAVLink client) talks to this exactly as to a PX4 HippoCampus (docs/design.md §8):

- HEARTBEAT (type SUBMARINE, autopilot PX4, PX4 custom modes), SYS_STATUS, SYSTEM_TIME and
  EXTENDED_SYS_STATE at 1 Hz (HEARTBEAT also at once on every arming/mode change);
  ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ODOMETRY (local NED, body FRD velocity
  and rates) at ``telemetry_rate`` (default 50 Hz), each changeable with
  MAV_CMD_SET_MESSAGE_INTERVAL.
- COMMAND_LONG / COMMAND_INT addressed to us (our sysid; our compid or 0) always get a
  COMMAND_ACK: arm/disarm (400, pre-arm checks, 21196 forces), DO_SET_MODE (176),
  REQUEST_MESSAGE (512: AUTOPILOT_VERSION, HOME_POSITION, the streamed messages),
  REQUEST_AUTOPILOT_CAPABILITIES (520), GET_HOME_POSITION (410), SET/GET_MESSAGE_INTERVAL
  (511/510), DO_FLIGHTTERMINATION (185); anything else is answered MAV_RESULT_UNSUPPORTED —
  among them REQUEST_PROTOCOL_VERSION (519): pymavlink 2.4.50's dialects lack PROTOCOL_VERSION,
  and MAVSDK does not need it.
- SET_ATTITUDE_TARGET feeds offboard control (:mod:`sitl.px4.commander`); offboard loss after
  ``COM_OF_LOSS_T`` applies ``COM_OBL_RC_ACT``.
- The PARAM protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE) over
  the :class:`~sitl.px4.param_table.ParamTable` built from ``px4_params/``; values set persist for
  the run and are read live (offboard loss settings here, attitude gains by the model through
  ``on_params_changed``). A PARAM_SET with the wrong type, a non-finite float or a value the
  model refuses (e.g. a negative gain) keeps the old value and answers with it (MAVSDK then
  reports WRONG_TYPE or TIMEOUT); an unknown name gets only a STATUSTEXT, as in PX4.
- PING and TIMESYNC requests are answered; SYSTEM_TIME goes out at 1 Hz.

The parts, one concept each: :mod:`sitl.px4.mavlink.transport` (URLs, the UDP socket and its peers),
:mod:`sitl.px4.mavlink.telemetry` (what the vehicle sends on its own and on request),
:mod:`sitl.px4.mavlink.commands` (commands, offboard setpoints, the commander's events),
:mod:`sitl.px4.mavlink.params` (the PARAM protocol), :mod:`sitl.px4.mavlink.onboard` (the model
as the endpoint sees it) and :mod:`sitl.px4.mavlink.vehicle`
(:class:`~sitl.px4.mavlink.vehicle.MavlinkVehicle` composing them, and its thread).
"""
