"""Numerical tolerances and sampling steps of the railroad model (all in metres)."""

S_TOLERANCE = 1e-9  # m: how far outside [0, length] a distance may be and still be clamped
NEWTON_TOLERANCE = 1e-10  # m (λ or s step) at which the Newton iterations stop, as paper Alg. 2
MIN_POINT_SPACING = 1e-3  # m between consecutive surveyed points
MAX_LENGTH_MISMATCH = 0.05  # relative difference of the two rail lengths
SAMPLE_SPACING = 5.0  # m between k-d tree samples of a rail (start points of projections)
TABLE_SPACING = 1.0  # m between left-rail samples of the right-rail distance table
CHUNK = 16384  # points per vectorised block of batch projections
