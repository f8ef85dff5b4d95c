"""Automated tuning of the drives' cascaded PIP loops (App. 7.1), bounded."""
