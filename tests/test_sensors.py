"""Wall pressure sensors against known pressure fields, at and near a wall (jisph.sensors)."""
import numpy as np
import pytest
import jax.numpy as jnp

from jisph.kernels import get_kernel
from jisph.scene import Sensor
from jisph.sensors import face_points, make_sensors, probe_pressure, sensor_pressures

RHO, G = 1000.0, 9.81
DX = 0.01
H = 1.3 * DX
DEPTH = 0.2  # free surface height; the wall is the plane x = 0, fluid in x > 0


def fluid_block(jitter=0.0, seed=0):
    """Fluid particles on the lattice in 0 < x < 0.2, 0 < y < DEPTH (centres dx/2 off the walls)."""
    g = np.arange(DX / 2, 0.2, DX)
    x = np.stack(np.meshgrid(g, np.arange(DX / 2, DEPTH, DX), indexing="ij"), -1).reshape(-1, 2)
    if jitter:
        x = x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * DX
    return x


def probe(points, x, p, threshold=0.1):
    k = get_kernel("wendland_c2", 2)
    return np.asarray(probe_pressure(jnp.asarray(points), jnp.asarray(x), jnp.asarray(p), k, H, DX**2, RHO,
                                     jnp.asarray([0.0, -G]), threshold))


def test_hydrostatic_field_is_read_exactly_on_and_off_the_wall():
    # the fluid sees the sensor from one side only; a plain average of p_k would read the pressure
    # at the particles' mean depth, the corrected one reads rho g (depth) at the point itself
    x = fluid_block(jitter=0.2)
    p = RHO * G * (DEPTH - x[:, 1])
    ys = np.array([0.03, 0.08, 0.15])
    for off in (0.0, 0.25 * DX, 0.5 * DX):  # on the wall and slightly off it, into the fluid
        pts = np.stack([np.full_like(ys, off), ys], -1)
        np.testing.assert_allclose(probe(pts, x, p), RHO * G * (DEPTH - ys), rtol=1e-5)


def test_plain_average_would_be_biased_which_the_correction_removes():
    # independent check that the test above can fail: with no correction (accel = 0) the
    # one-sided support reads the pressure some way below the sensor, i.e. too high near the bed
    x = fluid_block()
    p = RHO * G * (DEPTH - x[:, 1])
    k = get_kernel("wendland_c2", 2)
    pt = jnp.asarray([[0.0, 0.003]])  # 3 mm above the bed: the support is cut by wall and bed
    plain = float(probe_pressure(pt, jnp.asarray(x), jnp.asarray(p), k, H, DX**2, RHO, jnp.zeros(2))[0])
    exact = RHO * G * (DEPTH - 0.003)
    assert abs(plain / exact - 1) > 0.01


def test_a_horizontal_gradient_is_read_to_first_order():
    # p = rho g (D - y) + c x: the hydrostatic part is corrected exactly; the extra gradient c
    # normal to the wall is read from particles about h away, an O(c h) error
    x = fluid_block(jitter=0.2)
    c = 5.0e4  # Pa/m, e.g. an impact load decaying away from the wall
    p = RHO * G * (DEPTH - x[:, 1]) + c * x[:, 0]
    y = 0.08
    got = probe(np.array([[0.0, y]]), x, p)[0]
    exact = RHO * G * (DEPTH - y)
    assert 0 < got - exact < c * 2.0 * H


def test_dry_sensor_reads_zero_and_a_barely_wet_one_too():
    x = fluid_block()
    p = RHO * G * (DEPTH - x[:, 1])
    above = np.array([[0.0, DEPTH + 3 * H]])  # no fluid within the support
    assert probe(above, x, p)[0] == 0.0
    # at the surface the completeness is below a full support but above the threshold: it reads
    at_surface = np.array([[0.0, DEPTH - 0.5 * DX]])
    assert probe(at_surface, x, p)[0] > 0.0
    assert probe(at_surface, x, p, threshold=0.9)[0] == 0.0


def test_a_particle_at_the_edge_of_a_dry_probes_support_has_a_finite_derivative():
    """One particle just inside 2h of a probe: the kernel sum is about 1e-22, below the threshold, so
    the probe reads 0; in float32 that sum squared is 0, and the derivative of the discarded quotient
    was 0/0 (NaN: a dam-break gradient through the impact at one parameter value in eight)."""
    import jax

    k = get_kernel("wendland_c2", 2)
    pt = jnp.asarray([[0.0, 0.0]], jnp.float32)

    def read(y):
        x = jnp.stack([jnp.zeros_like(y), y])[None, :]
        return probe_pressure(pt, x, jnp.asarray([1000.0], jnp.float32), k, H, DX**2, RHO, jnp.asarray([0.0, -G]))[0]

    y = jnp.asarray(2 * H * (1 - 2e-6), jnp.float32)
    assert float(read(y)) == 0.0
    assert float(jax.grad(read)(y)) == 0.0  # NaN before


def test_face_average_of_a_transducer():
    # a 4.2 mm face centred at y on the wall: points across the face, tangential to the wall; in a
    # linear field their mean is the centre value
    pts = face_points((0.0, 0.08), (1.0, 0.0), 0.0042, 2)
    assert pts.shape == (5, 2)
    np.testing.assert_allclose(pts[:, 0], 0.0)
    np.testing.assert_allclose(pts[:, 1].mean(), 0.08)
    assert np.ptp(pts[:, 1]) <= 0.0042
    sens = [Sensor("a", (0.0, 0.08), (1.0, 0.0), face=0.0042), Sensor("b", (0.0, 0.02), (1.0, 0.0))]
    sp, owner, n = make_sensors(sens, 2)
    x = fluid_block(jitter=0.2)
    p = RHO * G * (DEPTH - x[:, 1])
    k = get_kernel("wendland_c2", 2)
    got = np.asarray(sensor_pressures(jnp.asarray(sp), owner, n, jnp.asarray(x), jnp.asarray(p), k, H, DX**2, RHO,
                                      jnp.asarray([0.0, -G])))
    np.testing.assert_allclose(got, RHO * G * (DEPTH - np.array([0.08, 0.02])), rtol=1e-5)


def test_3d_face_points_lie_on_the_wall_plane():
    pts = face_points((1.61, 0.015, 0.075), (-1.0, 0.0, 0.0), 0.0042, 3)
    assert pts.shape == (25, 3)
    np.testing.assert_allclose(pts[:, 0], 1.61)
    np.testing.assert_allclose(pts.mean(0), (1.61, 0.015, 0.075), atol=1e-12)


def test_a_sensor_off_the_walls_or_facing_the_solid_is_rejected_by_name():
    """Before anything compiles: outside the domain, in the middle of the water, pointing into the
    wall; a sensor on the wall facing the water is accepted (the shipped scenes' sensors too)."""
    import dataclasses

    import jisph
    from jisph.scene import Sensor
    from jisph.sensors import check_sensors

    tank = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02)
    check_sensors(tank)
    for sc in (jisph.scenes.lobovsky_dam_break(dim=2, dx=0.02), jisph.scenes.obstacle_dam_break(obstacle="cylinder")):
        check_sensors(sc)
    bad = {"outside the domain": Sensor("far", (5.0, 0.1), (-1.0, 0.0)),
           "away from the nearest solid surface": Sensor("mid", (0.2, 0.1), (-1.0, 0.0)),
           "does not point from the wall": Sensor("backwards", (0.0, 0.1), (-1.0, 0.0)),
           "components": Sensor("flat", (0.0,), (1.0,))}
    for msg, s in bad.items():
        with pytest.raises(ValueError, match=f"sensor '{s.name}'.*{msg}"):
            jisph.make_solver(dataclasses.replace(tank, sensors=(s,)))
    jisph.make_solver(dataclasses.replace(tank, sensors=(Sensor("left", (0.0, 0.1), (1.0, 0.0)),)))


def test_wall_surface_pressure_carries_the_stored_value_to_the_surface_point():
    """The stored wall value lives at the wall particle, d inside the solid; on a floor (n up) the
    surface point is d higher and its hydrostatic pressure rho0 g d lower, on a ceiling d lower and
    rho0 g d higher, on a vertical wall the same; with a = g (free fall) nothing changes. Dry stays 0."""
    from jisph.sensors import wall_surface_pressure

    g = np.array([0.0, -9.81])
    normal = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0]])
    depth = np.array([0.005, 0.005, 0.005, 0.005])
    p = np.array([1000.0, 1000.0, 1000.0, 0.0])
    out = wall_surface_pressure(p, depth, normal, 1000.0, g)
    np.testing.assert_allclose(out, [1000.0 - 9.81 * 5, 1000.0 + 9.81 * 5, 1000.0, 0.0])
    np.testing.assert_allclose(wall_surface_pressure(p, depth, normal, 1000.0, np.zeros((4, 2))), p)
