"""Bounds on the values of a scene, shared by the scene file reader (``scenes.io``) and the JSON importer
(``scenes.scene_json``): far beyond any real scene, they keep shapely / GEOS and the time arithmetic exact
(1e300 coordinates make GEOS fail, a 10**40 timestamp overflows int64 at score time)."""

MAX_COORD = 1e8  # |x|, |y| in metres (UTM northings are < 1e7)
MAX_HEADING = 1e4  # |heading| in radians (normalised where NAVSIM normalises)
MAX_SPEED = 1e3  # |vx|, |vy| in m/s
MAX_ACCEL = 1e4  # |ax|, |ay| in m/s^2 (and the other reference-trajectory columns)
MAX_SIZE = 1e3  # object length / width / height in metres
MAX_RADIUS = 1e5  # map radius in metres (NAVSIM: 100)
MAX_TIME_US = 10**18  # ego time in microseconds (int64, with room for the 5 s horizon)
