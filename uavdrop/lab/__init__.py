"""The laboratory: what measures the flight code and is never flown — Monte Carlo and fault
campaigns and their reports, every ``uavdrop bench``, the held-out scenes and the detectors'
training data, the link fuzzers and the flight-log durability check. Sits above the simulator
(``uavdrop.sim``) and the application; only the command line imports it."""
