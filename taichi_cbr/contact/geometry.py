"""Closest-point geometry of a point and a triangle facet (ball-wall contacts)."""

import taichi as ti

vec3 = ti.types.vector(3, ti.f64)


@ti.func
def closest_point_on_triangle(p: vec3, a: vec3, b: vec3, c: vec3) -> vec3:
    """Closest point to ``p`` on triangle abc (face, edge or vertex region) [m].

    Voronoi-region method (Ericson, Real-Time Collision Detection, sec. 5.1.5).
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab.dot(ap)
    d2 = ac.dot(ap)
    result = vec3(0.0)
    done = False
    if d1 <= 0.0 and d2 <= 0.0:
        result = a
        done = True
    bp = p - b
    d3 = ab.dot(bp)
    d4 = ac.dot(bp)
    if not done and d3 >= 0.0 and d4 <= d3:
        result = b
        done = True
    vc = d1 * d4 - d3 * d2
    if not done and vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        result = a + (d1 / (d1 - d3)) * ab
        done = True
    cp = p - c
    d5 = ab.dot(cp)
    d6 = ac.dot(cp)
    if not done and d6 >= 0.0 and d5 <= d6:
        result = c
        done = True
    vb = d5 * d2 - d1 * d6
    if not done and vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        result = a + (d2 / (d2 - d6)) * ac
        done = True
    va = d3 * d6 - d5 * d4
    if not done and va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        result = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b)
        done = True
    if not done:
        denom = 1.0 / (va + vb + vc)
        result = a + ab * (vb * denom) + ac * (vc * denom)
    return result
