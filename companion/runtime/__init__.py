"""The asyncio edges on the vehicle: MAVSDK link, detection input, service loop, run log, config."""
