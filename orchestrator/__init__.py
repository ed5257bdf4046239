"""railcosim orchestrator: scenarios, coupling, MCAP recording and the command line."""
