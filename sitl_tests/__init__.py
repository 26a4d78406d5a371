"""Tests that need more than a unit: the reliability campaign and the ArduPilot SITL tests."""
