"""Analysis of run directories: the test-mode table, learning progress, throw labels, grasp histograms
(Fig. 9-10), plots (Fig. 8) and video. Reads logs; imports ``loop.log`` and ``cell`` at most."""
