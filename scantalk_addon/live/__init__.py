"""Liveliness room: blinks, gaze saccades, speech-following head motion and the jaw follow of teeth and tongue.

What the network does not do (its training data has no blinks, its head is still, it moves teeth vertex by
vertex): seeded curves and rigid motions, numpy only, written beside the network's result, never into it.
May import errors, audio, mesh, align, motion and solve.
"""
