"""The application: the asyncio process that flies (Application, mission phases and failsafes,
preflight, supervisor, systemd service glue, the flight log's attachment) and the assembly of a
real flight (``flight``). Imports the stages, links, log and model; never the simulator or the
laboratory."""
