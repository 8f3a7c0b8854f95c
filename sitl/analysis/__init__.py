"""Analysis tools that reproduce the thesis experiments (chapter 4) as tables and figures.

``hippo analyse NAME [--out DIR] [--quick]`` runs one experiment and writes ``table.md``,
``table.csv``, ``summary.json`` and ``figure.png`` into ``DIR`` (default
``runs/analysis/NAME``):

* ``body-rates`` — attitude step responses of the vehicle under PX4's attitude controller
  (thesis 4.1): time constants and peak body rates, to choose ω_max;
* ``timing`` — computation time of generation and of each feasibility stage per planning
  step and per candidate (4.2);
* ``open-loop`` — one trajectory planned once and flown without re-planning, for the nominal
  vehicle and for model mismatch (4.3);
* ``closed-loop`` — ring catching with re-planning every step (implicit feedback) over
  scenarios and seeds (4.4);
* ``campaign`` — ring catching over N randomized scenarios (moving rings, tilt, depth,
  obstacles, camera faults, model mismatch) on a Dask cluster, with failure classes;
* ``run --log DIR`` — one recorded run (vehicle, demo) from its log alone;
* ``detection`` — the ring's pose from rendered camera frames against the truth (accuracy
  over distance and view angle, decode range, covariance consistency).

Each module exposes ``add_arguments(parser)`` and ``run(args) -> Report``.
"""

EXPERIMENTS = {
    "body-rates": "sitl.analysis.body_rates",
    "timing": "sitl.analysis.timing",
    "open-loop": "sitl.analysis.open_loop",
    "closed-loop": "sitl.analysis.closed_loop",
    "campaign": "sitl.analysis.campaign",
    "run": "sitl.analysis.run_log",
    "detection": "sitl.analysis.detection",
}
