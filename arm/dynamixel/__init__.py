"""Dynamixel Protocol 2.0: pure packet encoding/decoding and the XL430-W250 control table.

Nothing in this package opens a port; it takes bytes and returns packets (and back).
"""
