"""The flight log: console/journal output, the MCAP recorder, its topics and the reader."""
