"""Tests of usd_layered_ground/cli.py and usd_layered_ground/commands/."""
