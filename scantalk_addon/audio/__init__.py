"""Sound in: any WAV (and FLAC/OGG/MP3 with the optional soundfile package) to the 16 kHz mono,
normalised waveform HuBERT expects, read a block at a time.

May import: `errors`.
"""
