import numpy as np
import pytest

from mi_face import lighting


def _quadrature(n=200):
    d, dA = lighting.envmap_directions(n, 2 * n)
    return d.reshape(-1, 3), dA.ravel()


def test_basis_is_orthonormal():
    d, w = _quadrature()
    Y = lighting.sh_basis_np(d)
    G = (Y * w[:, None]).T @ Y
    assert np.allclose(G, np.eye(9), atol=2e-4)


def test_basis_matches_conventions_table():
    x, y, z = 0.48, -0.6, 0.64
    Y = lighting.sh_basis(x, y, z)
    assert Y[1] == pytest.approx(0.488603 * y) and Y[3] == pytest.approx(0.488603 * x)
    assert Y[5] == pytest.approx(1.092548 * y * z)
    assert Y[6] == pytest.approx(0.315392 * (3 * z * z - 1))


def test_irradiance_is_cosine_weighted_integral():
    rng = np.random.default_rng(0)
    L = rng.normal(size=(3, 9))
    d, w = _quadrature(300)
    radiance = lighting.sh_basis_np(d) @ L.T  # (M, 3)
    for n in np.array([[0, 0, 1.0], [0.6, 0.0, 0.8], [-0.48, 0.6, 0.64]]):
        cos = np.clip(d @ n, 0, None)
        E_num = (radiance * (cos * w)[:, None]).sum(0)
        E = lighting.irradiance(L, n[None])[0]
        assert np.allclose(E, E_num, rtol=2e-3, atol=2e-3 * np.abs(E_num).max())


def test_gamma_shading_equals_lambertian_radiance():
    rng = np.random.default_rng(1)
    gamma = rng.normal(size=(3, 9))
    n = rng.normal(size=(20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    L = lighting.gamma_to_radiance(gamma)
    assert np.allclose(lighting.shading(gamma, n), lighting.irradiance(L, n) / np.pi,
                       rtol=1e-4, atol=1e-5)
    assert np.allclose(lighting.radiance_to_gamma(L), gamma)


def test_envmap_projection_round_trip():
    L = np.zeros((3, 9))
    L[:, 0] = 2.0
    L[:, 2] = [0.5, 0.4, 0.3]  # light from +z: non-negative everywhere
    img, removed = lighting.sh_to_envmap(L, 64, 128)
    assert np.all(removed == 0)
    assert np.allclose(lighting.envmap_to_sh(img), L, atol=2e-3)


def test_negative_sh_is_clamped_and_reported():
    L = np.zeros((3, 9))
    L[:, 0], L[:, 3] = 0.2, 1.0
    img, removed = lighting.sh_to_envmap(L)
    assert img.min() >= 0 and np.all(removed > 0.05)


def test_rotate_sh_rotates_the_environment():
    L = np.zeros((3, 9))
    L[:, 0], L[:, 2] = 1.0, 0.8  # bright towards +z
    R = lighting.rotation_y(np.pi / 2)  # +z -> +x
    L2 = lighting.rotate_sh(L, R)
    assert np.allclose(L2[:, 3], 0.8, atol=1e-3) and np.allclose(L2[:, 2], 0, atol=1e-3)
    assert np.allclose(L2[:, 0], 1.0, atol=1e-3)


def test_envmap_of_wrong_shape():
    with pytest.raises(ValueError):
        lighting.envmap_to_sh(np.zeros((10, 3)))


def test_real_hdr_map_projects(shared_data):
    from mi_face.data.images import read_image

    img = read_image(shared_data / "envmaps" / "studio_small_03_1k.hdr")
    assert img.shape == (512, 1024, 3)
    L = lighting.envmap_to_sh(img)
    assert np.all(L[:, 0] > 0)
    d, dA = lighting.envmap_directions(*img.shape[:2])
    # Band 1 is the map's energy-weighted mean direction: (L11, L1-1, L10) / 0.488603 is the
    # integral of L(w) w, an exact identity that pins down the frame.
    first_moment = np.einsum("hwc,hwk,hw->ck", img, d, dA)
    assert np.allclose(L[:, [3, 1, 2]] / 0.488603, first_moment, rtol=1e-4, atol=1e-6)
    # The irradiance of the SH reconstruction equals the formula (truncation itself is what
    # the validation study measures).
    dr, dAr = lighting.envmap_directions(128, 256)
    full = lighting.sh_basis_np(dr) @ L.T  # unclamped reconstruction
    for n in np.array([[0, 0, 1.0], [0, 1.0, 0], [0.6, 0, -0.8]]):
        E_num = np.einsum("hwc,hw->c", full, np.clip(dr @ n, 0, None) * dAr)
        assert np.allclose(lighting.irradiance(L, n[None])[0], E_num, rtol=5e-3)
