"""Numerical tolerances and sampling steps of the railroad model (all in metres)."""

S_TOLERANCE = 1e-6  # m: how far (1 µm) outside [0, length] a distance may be and still be clamped
NEWTON_TOLERANCE = 1e-10  # m (λ or s step) at which the Newton iterations stop, as paper Alg. 2
MIN_POINT_SPACING = 1e-3  # m between consecutive surveyed points
MAX_LENGTH_MISMATCH = 0.05  # relative difference of the two rail lengths
SAMPLE_SPACING = 5.0  # m between k-d tree samples of a rail (start points of projections)
TABLE_SPACING = 1.0  # m between left-rail samples of the right-rail distance table
CHUNK = 16384  # points per vectorised block of batch projections

# Bounds on input (issue 18: every file loads or fails at bounded cost, nonsense does not load)
MAX_FILE_BYTES = 256 * 2**20  # bytes of a track file (10⁶ points per rail take ~130 MB)
MAX_POINTS = 2_000_000  # points per rail
MAX_POINT_SPACING = 1000.0  # m between consecutive surveyed points
MAX_COORDINATE = 1e8  # m: largest ECEF coordinate magnitude (the Moon is at 3.8e8 m)
DEFAULT_RAIL_HEAD_DISTANCE = 1.5  # m between the rails' running lines (track-file key)
GAUGE_RANGE = (0.5, 2.0)  # m: rail separation accepted without rail_head_distance (narrow to broad)
GAUGE_TOLERANCE = 0.1  # m: allowed |rail separation − rail_head_distance| anywhere
MAX_TABLE = 200_001  # right-rail table entries beyond one per knot (bounds cost of long lines)
MAX_SAMPLES = 200_001  # k-d tree samples beyond two per knot
QUOTE_CHARS = 80  # characters of an offending value quoted in an error message
