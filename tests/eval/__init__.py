"""Tests of dsnvo.eval."""
