import numpy as np

from mi_face.model import albedo


def test_white_diffuser_is_white():
    rgb = albedo.spectrum_to_linear_srgb(np.ones(len(albedo.WAVELENGTHS)))
    assert np.allclose(rgb, 1.0, atol=2e-3)


def test_skin_darkens_with_melanin_and_reddens_with_blood():
    light, dark = albedo.skin_rgb(0.01, 0.02), albedo.skin_rgb(0.4, 0.02)
    assert np.all(dark < light)
    assert light[0] > light[1] > light[2]  # skin is red > green > blue
    pale, flushed = albedo.skin_rgb(0.03, 0.005), albedo.skin_rgb(0.03, 0.08)
    assert flushed[0] / flushed[1] > pale[0] / pale[1]


def test_reflectance_is_physical():
    R = albedo.skin_reflectance(np.array([0.005, 0.1, 0.43]), 0.03)
    assert R.shape == (3, len(albedo.WAVELENGTHS))
    assert np.all((R > 0) & (R < 1))
    # Longer wavelengths penetrate and return more light (the red rise of skin spectra).
    assert np.all(R[:, -1] > R[:, 20])


def test_albedo_model_on_builtin(builtin):
    m = builtin
    assert np.all((m.albedo_mean >= 0) & (m.albedo_mean <= 1))
    lips = m.albedo_mean[m.landmarks[48:60]]
    forehead = m.albedo_mean[np.argmax(m.mean_shape[:, 1] * m.regions["face"])]
    assert (lips[:, 0] / lips[:, 1]).mean() > forehead[0] / forehead[1]
    # Sigma-scaled: basis norms equal the stored sigmas; leading mode = overall skin tone.
    norms = np.linalg.norm(m.albedo_basis.reshape(m.n_alb, -1), axis=1)
    assert np.allclose(norms, m.albedo_sigma, rtol=1e-4)
    tone = m.albedo_basis[0][m.regions["skin"]]
    assert np.all(np.sign(tone) == np.sign(tone[0]))
    rng = np.random.default_rng(0)
    samples = np.stack([m.albedo(rng.standard_normal(m.n_alb)) for _ in range(20)])
    assert samples[..., 0].std(axis=0).mean() > 0.02  # visible variation across faces


def test_detail_basis_is_smooth_colour_change_on_the_face(builtin):
    m = builtin
    basis, sigma = albedo.detail_basis(m, 6)
    assert basis.shape == (12, m.n_vertices, 3) and sigma.shape == (12,)
    assert np.all(basis[:, ~m.face_mask] == 0)  # only the face area changes
    # Each mode is a chromophore's direction times a field relative to the mean albedo.
    face = np.flatnonzero(np.abs(basis).sum((0, 2)) > 0)
    assert len(face) > 0.8 * m.face_mask.sum()  # all but the face area's islands
    rel = basis[:, face] / m.albedo_mean[face][None]
    for j, direction in enumerate((albedo.MELANIN_DIRECTION, albedo.HAEMOGLOBIN_DIRECTION)):
        field = rel[j * 6:(j + 1) * 6, :, 2] / direction[2]
        np.testing.assert_allclose(rel[j * 6:(j + 1) * 6],
                                   field[..., None] * direction, atol=1e-9)
        # Unit RMS fields times sigma, independent (orthogonal in the area-weighted inner
        # product, nearly so in the plain one), none of them the constant.
        np.testing.assert_allclose(np.sqrt((field**2).mean(1)), sigma[0], rtol=1e-6)
        corr = np.corrcoef(np.vstack([field, np.ones(field.shape[1]) + 1e-9 * field[0]]))
        assert np.linalg.cond(corr[:6, :6]) < 10
        assert np.all(np.abs(field.mean(1)) < 0.3 * sigma[0])
    # Smooth: neighbours differ far less than the field's range (a low harmonic; steeper only
    # at the tips of the eye and mouth openings, as the Neumann problem there is).
    e = m.triangles[:, :2]
    on = np.zeros(m.n_vertices, bool)
    on[face] = True
    both = on[e].all(1)
    first = basis[0, :, 2]
    steps = np.abs(first[e[both, 0]] - first[e[both, 1]])
    assert np.percentile(steps, 95) < 0.02 * np.ptp(first[face])
