"""The experiment runner: campaigns on the rig, phase-locked, recorded, safe on every exit."""
