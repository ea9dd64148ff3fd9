"""The STRAS simulator layer: kinematics, tissue, OCT geometry, contact, actuation, model errors.

No gymnasium here.
"""
