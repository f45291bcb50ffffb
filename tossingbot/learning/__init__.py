"""Learning: the network f(I, p), its rotations, the methods of Sec. VII-B as registered objects, the label
rules, epsilon-greedy choices, prioritised replay, the learner and its owner thread, checkpoints, Regression-PoP
pre-training and the shipped weights. Imports ``perception`` and ``cell.config`` (pre-training reads the cell)."""
