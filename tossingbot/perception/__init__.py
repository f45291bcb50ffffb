"""Perception: RGB-D heightmaps of the bin (Sec. III-A) and landing tracking from the overhead camera (Sec. VI).
Plain functions and one tracker class; imports only numpy/OpenCV and ``planning``."""
