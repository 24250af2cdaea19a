#!/usr/bin/env python
"""Replay a trained policy in PyBullet and report the sim-to-sim gap (issue #5: not implemented yet)."""

import sys

if __name__ == "__main__":
    sys.exit("validate_pybullet.py is not implemented yet (issue #5); nothing was run.")
