"""mavgen output for xml/continuum.xml (do not edit; python -m mavlink_bridge.dialect)."""
