"""The simulated world behind the links: physics, target, wind, renderer, simulated autopilots and
Arduino, faults, scenarios, the session that puts them behind the application, SITL coupling."""
