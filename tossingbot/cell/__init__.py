"""The cell: its configuration file, the ``CellIO`` contract the loop talks to, and its simulated and UR
implementations (with the gripper and camera factories of a real cell). Imports ``planning``, ``drivers`` and
``perception`` (heightmaps for the UR bin check); nothing from ``learning`` or ``loop``."""
