"""Field tools: identification of the inner loops, camera and load-cell calibration."""
