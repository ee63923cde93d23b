"""Audio estimate (placeholder replaced below)."""
def audio_estimate(left, right, *, fps, max_offset_s):
    return None, None
