"""Railroad model (placeholder, being written)."""

class TrackModel:  # noqa: D101
    pass


def load_track(path):  # noqa: D103
    raise NotImplementedError
