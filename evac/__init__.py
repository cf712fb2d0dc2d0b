"""Congestion-aware indoor evacuation with AR devices (after "Congestion-aware Evacuation Routing using
Augmented Reality Devices", ICRA 2020): visual mapping, localization, density maps, routing, a server,
crowd simulation.

Layers, bottom to top (a module imports only from its own part or from parts below it):
``core`` (errors, cache, camera, trajectories, geometry) < ``floorplan`` < ``density``, ``mapping`` <
``routing``, ``localize`` < ``sim``, ``synth``, ``server`` < ``harness`` (replay, footage, demo) < ``cli``.
"""

__version__ = "0.1.0"
