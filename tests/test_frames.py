import numpy as np

from mirrorlab.frames import apply_R, apply_T, invert_T, make_T, rotation_from_rotvec, rotvec_from_rotation


def test_transform_conventions_compose_and_invert(rng):
    # T_a_b maps b -> a; T_a_c = T_a_b @ T_b_c; inverse undoes
    R1 = rotation_from_rotvec(rng.normal(size=3))
    R2 = rotation_from_rotvec(rng.normal(size=3))
    T_a_b = make_T(R1, rng.normal(size=3) * 100)
    T_b_c = make_T(R2, rng.normal(size=3) * 100)
    p_c = rng.normal(size=(5, 3)) * 50
    p_a = apply_T(T_a_b, apply_T(T_b_c, p_c))
    np.testing.assert_allclose(apply_T(T_a_b @ T_b_c, p_c), p_a, atol=1e-10)
    np.testing.assert_allclose(apply_T(invert_T(T_a_b @ T_b_c), p_a), p_c, atol=1e-10)
    d = rng.normal(size=(5, 3))
    np.testing.assert_allclose(apply_R(T_a_b, d), d @ R1.T, atol=1e-12)


def test_rotvec_round_trip_including_near_pi(rng):
    for w in [rng.normal(size=3), np.array([1e-10, 0, 0]), np.array([0, 0, np.pi - 1e-8]), np.array([0.0, np.pi, 0.0])]:
        R = rotation_from_rotvec(w)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotation_from_rotvec(rotvec_from_rotation(R)), R, atol=1e-7)
