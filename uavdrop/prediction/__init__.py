"""The prediction stage of the data flow (docs/architecture.md).

Imports only lower stages, links, log, model, state, config and clock."""
