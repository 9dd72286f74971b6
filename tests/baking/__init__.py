"""Tests of usd_layered_ground/baking/."""
