"""Test support: the toy datasets and the small test world (not shipped in the wheel)."""
