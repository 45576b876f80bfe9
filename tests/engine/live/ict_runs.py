"""What the live tests' CLI runs on the ICT rig share."""

# The network's motion is only the solve's input in these runs: what they check (moods, blinks, gaze, brows and
# nods laid over the solved weights) does not depend on the resolution the network ran at. On a 2,000-vertex
# proxy of the ICT skin (13k vertices) a run takes about a quarter of the time (10 s of speech: 80 -> 22 s).
ICT_PROXY = ["--proxy", "2000"]
