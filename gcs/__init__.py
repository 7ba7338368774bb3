"""Ground-station library and CLI: speaks only MAVLink, imports neither ``flightstack`` nor ``sim``."""
