"""PX4-like SITL stand-in for the HippoCampus micro AUV, grouped by what it simulates.

Layers, each importing only those before it (and the shared models of ``companion``;
``companion`` never imports ``sitl``):

- :mod:`sitl.vehicle` — the vehicle's physics: Fossen 6-DOF dynamics with added mass
  (:mod:`~sitl.vehicle.dynamics`), thrusters and allocation (:mod:`~sitl.vehicle.thrusters`),
  the tank, obstacles and moving ring with the contact and ring-pass tests
  (:mod:`~sitl.vehicle.world`);
- :mod:`sitl.px4` — PX4's side: the UUV attitude controller
  (:mod:`~sitl.px4.attitude_control`), the commander (:mod:`~sitl.px4.commander`), the
  parameter table (:mod:`~sitl.px4.param_table`) and the MAVLink endpoint
  (:mod:`sitl.px4.mavlink`); it does not import :mod:`sitl.vehicle`;
- :mod:`sitl.sensors` — the simulated camera (:mod:`~sitl.sensors.camera`);
- :mod:`sitl.simulation` — scenarios and runs: scenarios (:mod:`~sitl.simulation.scenario`, the TOML
  files in ``sitl/simulation/scenarios/``), the stepping loop joining physics and PX4's attitude
  controller (:mod:`~sitl.simulation.sim`), the lock-step closed loop
  (:mod:`~sitl.simulation.lockstep`), the ``hippo sitl`` assembly (:mod:`~sitl.simulation.runner`)
  and the campaign's case generator (:mod:`~sitl.simulation.campaign`);
- :mod:`sitl.analysis` (``hippo analyse``) and :mod:`sitl.bench` (``hippo bench sitl`` and
  ``stand-in``) on top.
"""
