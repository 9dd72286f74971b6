"""Tests of usd_layered_ground/api.py."""
