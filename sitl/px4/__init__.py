"""PX4's side: attitude controller, commander, parameter table and the MAVLink endpoint."""
