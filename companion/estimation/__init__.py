"""Ring estimation: the detection datagram format and the ring's Kalman filter (no I/O)."""
