"""Operator tools off the flight path: inner-loop identification, camera and load-cell calibration,
flight-log plots and replay."""
