"""Constants, vector types and grid helpers shared by the engine's kernels."""

import taichi as ti

vec3 = ti.types.vector(3, ti.f64)
ivec3 = ti.types.vector(3, ti.i32)

MAX_BODIES = 8
HUGE = 1.0e300
# team stepping (DemState.step_team): loop items per member, barrier poll limits
TEAM_BLOCK = 512
TEAM_START_POLLS = 200_000_000  # a few seconds of polling: a member that has not started by then is late or never will
TEAM_RUN_POLLS = 1 << 62  # no limit once all members run
# a member that polled this long at a barrier (a few ms: its partner was descheduled) has the
# launch end after the next step, so that the host sees the busy machine (engine/threads.py)
TEAM_SLOW_POLLS = 500_000
TEAM_NOT_SLOW = 2**31 - 1  # team_sync[3] when no member has waited that long
RECORD_SLOTS = 3  # wall bodies whose load a stepping kernel can record after every step (piston, ring, base)
# stress servo run by the stepping kernels (DemState.servo_cfg / servo_out entries)
SERVO_AXIS, SERVO_TARGET, SERVO_AREA, SERVO_ALPHA, SERVO_MAX_SPEED, SERVO_TOLERANCE, SERVO_INTERVAL, \
    SERVO_TRAVEL_LIMIT, SERVO_MASS = 0, 3, 4, 5, 6, 7, 8, 9, 10
SERVO_CFG_SIZE = 11
SERVO_STRESS, SERVO_SPEED, SERVO_CONTACTS, SERVO_HELD, SERVO_TRAVEL, SERVO_STEPS, SERVO_PEAK = range(7)

# per-ball fields that follow a ball when the balls are re-ordered in memory
PERSISTENT_VECTOR_FIELDS = ("pos", "vel", "omega")
PERSISTENT_SCALAR_FIELDS = ("radius", "mass", "inertia", "kn", "ks", "mu")
PERSISTENT_INT_FIELDS = ("cls", "ball_id")


@ti.func
def _cell_coords(x, origin, inv_h, dims):
    c = ti.cast(ti.floor((x - origin) * inv_h), ti.i32)
    for k in ti.static(range(3)):
        c[k] = ti.max(0, ti.min(dims[k] - 1, c[k]))
    return c


@ti.func
def _inside_box(x, lo, hi, margin):
    """True if point x lies in the box [lo - margin, hi + margin] [m]."""
    inside = True
    for k in ti.static(range(3)):
        if x[k] < lo[k] - margin or x[k] > hi[k] + margin:
            inside = False
    return inside
