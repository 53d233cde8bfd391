"""Orchestration over the library packages.

The experiment grid and its launchers, the frame-selection experiment, the demo. Nothing below
imports from here.
"""
