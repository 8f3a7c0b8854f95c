"""PX4-like SITL stand-in for the HippoCampus micro AUV.

Physics (:mod:`sitl.dynamics`, Fossen 6-DOF with added mass), thrusters and allocation
(:mod:`sitl.thrusters`), PX4's UUV attitude controller (:mod:`sitl.attitude_control`), the tank,
obstacles and moving ring with the catch test (:mod:`sitl.world`), scenarios
(:mod:`sitl.scenario`) and the stepping loop (:mod:`sitl.sim`). ``sitl`` may import the shared
models from ``companion``; ``companion`` never imports ``sitl``.
"""
