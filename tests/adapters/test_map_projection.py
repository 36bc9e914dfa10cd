"""Map projections (data_adapters.projection) against values known or derived by hand: UTM at
the equator and on the central meridian, an MGRS coordinate from a public test suite, MGRS
letters derived from the lettering rules, the tangent plane against the meridian radius, and
round trips."""

from __future__ import annotations

import numpy as np
import pytest

from data_adapters.errors import InputError
from data_adapters.projection import (
    A_WGS84,
    F_WGS84,
    local_cartesian_projector,
    mgrs_projector,
    mgrs_square,
    origin_projector,
    projector_from_yaml,
    tm_forward,
    tm_inverse,
    tm_origin_projector,
    utm,
    utm_zone,
)


def test_utm_known_values():
    # (0°, 0°) in zone 31: the textbook value 166 021.443 m E, 0 m N
    e, n = utm(0.0, 0.0, 31, False)
    assert e == pytest.approx(166021.4431, abs=1e-3) and n == 0.0
    # on the central meridian the northing is 0.9996 × the meridian arc, 4 984 944.378 m to 45°
    e, n = utm(45.0, 3.0, 31, False)
    assert e == pytest.approx(500000.0, abs=1e-9)
    assert n == pytest.approx(0.9996 * 4984944.378, abs=1e-3)
    e, n = utm(-45.0, 3.0, 31, True)  # southern hemisphere: false northing 10 000 km
    assert n == pytest.approx(10_000_000.0 - 0.9996 * 4984944.378, abs=1e-3)
    assert [utm_zone(v) for v in (-180.0, -0.1, 0.0, 139.7, 179.9)] == [1, 30, 31, 54, 60]


def test_mgrs_coordinate_of_a_public_test_suite():
    # ngageoint/opensphere mgrs.test.js: 13SED1714696655 ↔ 39.7195959962 N, 104.7999483247 W
    x, y = mgrs_projector("13SED").project(np.array(39.7195959962), np.array(-104.7999483247))
    assert x == pytest.approx(17146.0, abs=0.01) and y == pytest.approx(96655.0, abs=0.01)


@pytest.mark.parametrize("lat,lon,x,y", [
    # nodes 8, 42 and 46 of a public Autoware map in MGRS square 54SUE (the AI Challenge 2025
    # course, Te2hi-ro/aichallenge_2025 lanelet2_map.osm): lat/lon and Vector Map Builder's
    # local_x/local_y, written to 0.1 mm
    (35.62581953015, 139.78142932763, 89653.9564, 43131.2322),
    (35.62637784709, 139.78149161858, 89660.3646, 43193.0885),
    (35.62609596158, 139.78175691852, 89684.0022, 43161.5253),
])
def test_mgrs_matches_a_real_autoware_map(lat, lon, x, y):
    gx, gy = mgrs_projector("54SUE").project(np.array(lat), np.array(lon))
    assert (gx, gy) == pytest.approx((x, y), abs=2e-4)


@pytest.mark.parametrize("lat,lon,grid", [
    # Tokyo Station, zone 54 (54 mod 3 = 0: columns S..Z), E 388 km → 3rd column 'U'; N 3 949 km
    # → 39, even zone: row (39 + 5) mod 20 = 4 → 'E'
    (35.6812, 139.7671, "54SUE"),
    # Sydney, zone 56 (56 mod 3 = 2: columns J..R), E 334 km → 'L'; N 6 252 km → 62, even zone:
    # (62 + 5) mod 20 = 7 → 'H'; band H (32°–24° S)
    (-33.8568, 151.2153, "56HLH"),
])
def test_mgrs_letters_follow_the_rules(lat, lon, grid):
    zone, south, e0, n0 = mgrs_square(grid)
    e, n = utm(lat, lon, zone, south)
    assert 0 <= e - e0 < 100_000 and 0 <= n - n0 < 100_000
    x, y = mgrs_projector(grid).project(np.array(lat), np.array(lon))
    assert (x, y) == pytest.approx((e - e0, n - n0))


@pytest.mark.parametrize("bad", ["54SUI", "54SAE", "61SUE", "54", "54XUEE"])
def test_bad_mgrs_grid(bad):
    with pytest.raises(InputError, match="MGRS|column"):
        mgrs_square(bad)


def test_round_trips():
    rng = np.random.default_rng(1)
    lat = rng.uniform(-80, 84, 200)
    lon0 = rng.uniform(-177, 177, 200)
    lon = lon0 + rng.uniform(-3, 3, 200)
    x, y = tm_forward(lat, lon, lon0)
    la, lo = tm_inverse(x, y, lon0)
    np.testing.assert_allclose(la, lat, atol=1e-10)
    np.testing.assert_allclose(lo, lon, atol=1e-10)


def test_origin_projector_is_utm_relative_to_the_origin():
    p = origin_projector(35.0, 139.0)
    x, y = p.project(np.array([35.0]), np.array([139.0]))
    assert (x[0], y[0]) == (0.0, 0.0)
    e0, n0 = utm(35.0, 139.0, 54, False)
    e, n = utm(35.01, 139.02, 54, False)
    x, y = p.project(np.array([35.01]), np.array([139.02]))
    assert (x[0], y[0]) == pytest.approx((e - e0, n - n0))


def test_tangent_plane_against_the_meridian_radius():
    lat0 = 48.0
    e2 = F_WGS84 * (2 - F_WGS84)
    m = A_WGS84 * (1 - e2) / (1 - e2 * np.sin(np.radians(lat0)) ** 2) ** 1.5
    x, y = local_cartesian_projector(lat0, 11.0).project(np.array([lat0 + 1e-4]),
                                                          np.array([11.0]))
    assert x[0] == pytest.approx(0.0, abs=1e-9)
    assert y[0] == pytest.approx(m * np.radians(1e-4), abs=1e-4)  # 11.1 m, to 0.1 mm


def test_transverse_mercator_about_the_origin():
    p = tm_origin_projector(36.8, 128.09, 0.9996)
    x, y = p.project(np.array([36.8, 36.9]), np.array([128.09, 128.09]))
    assert (x[0], y[0]) == (0.0, 0.0)
    _, n0 = tm_forward(36.8, 128.09, 128.09)
    _, n1 = tm_forward(36.9, 128.09, 128.09)
    assert x[1] == pytest.approx(0.0, abs=1e-6) and y[1] == pytest.approx(0.9996 * (n1 - n0))


def test_projector_yaml(tmp_path):
    f = tmp_path / "map_projector_info.yaml"
    f.write_text("projector_type: MGRS\nvertical_datum: WGS84\nmgrs_grid: 54SUE\n")
    assert projector_from_yaml(f).name == "MGRS grid 54SUE"
    f.write_text("projector_type: LocalCartesianUTM\nvertical_datum: WGS84\nmap_origin:\n"
                 "  latitude: 35.0  # degrees\n  longitude: 139.0\n  altitude: 0.0\n")
    x, y = projector_from_yaml(f).project(np.array([35.01]), np.array([139.02]))
    want = origin_projector(35.0, 139.0).project(np.array([35.01]), np.array([139.02]))
    assert (x[0], y[0]) == pytest.approx((want[0][0], want[1][0]))
    f.write_text("projector_type: TransverseMercator\nmap_origin:\n  latitude: 36.8\n"
                 "  longitude: 128.09\nscale_factor: 1.0\n")
    assert "scale 1.0" in projector_from_yaml(f).name
    for text, field in (("projector_type: Local\n", "projector_type"),
                        ("projector_type: MGRS\n", "mgrs_grid"),
                        ("projector_type: LocalCartesian\nmap_origin:\n  latitude: x\n",
                         "map_origin"),
                        *((f"projector_type: TransverseMercator\nmap_origin:\n  latitude: 36.8"
                           f"\n  longitude: 128.09\nscale_factor: {bad}\n", "scale_factor")
                          for bad in ("0", "-1", "nan", "1e308"))):
        f.write_text(text)
        with pytest.raises(InputError) as exc:
            projector_from_yaml(f)
        assert exc.value.file == str(f) and exc.value.field == field
