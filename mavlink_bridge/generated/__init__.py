"""mavgen output for xml/continuum.xml; regenerate: python -m mavlink_bridge.dialect"""
