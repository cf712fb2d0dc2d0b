"""Crowd evacuation simulation and egress experiments (own simulator, JuPedSim cross-check)."""
