"""Logging: console/journal output now; the flight-log recorder and plots join later."""
