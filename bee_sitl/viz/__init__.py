"""Drawing shared by every command: tunnel top views, flow panels, trajectories, curves.

Imports only ``tunnels`` and ``bee_sitl.task`` (and matplotlib), so anything in ``bee_sitl``
may draw with it, the env included."""
