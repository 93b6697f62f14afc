"""The simulated sensors: depth models (``models.DEPTH_MODELS``), RGB noise and the
detector-like key points."""
