"""Tip IMU input, frames, and contact-force estimation."""
