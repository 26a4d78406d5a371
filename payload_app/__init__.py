"""The payload service: config, loops, perching, failsafes, logging, CLI and demo."""
