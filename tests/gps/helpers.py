"""Random local models and controllers, and Monte-Carlo rollouts in them, for the MDGPS tests."""

import numpy as np

import gps


def spd(rng, count, size, scale=1.0):
    """``count`` random symmetric positive definite ``(size, size)`` matrices."""
    L = rng.standard_normal((count, size, size)) / np.sqrt(size)
    return scale * (L @ np.swapaxes(L, 1, 2) + 0.5 * np.eye(size))


def random_model(seed=0, horizon=6, n=3, m=2):
    """A random time-varying local model with process noise and an initial spread."""
    rng = np.random.default_rng(seed)
    return gps.LinearGaussianDynamics(
        A=np.eye(n) + 0.3 * rng.standard_normal((horizon, n, n)),
        B=rng.standard_normal((horizon, n, m)), c=0.1 * rng.standard_normal((horizon, n)),
        noise=spd(rng, horizon, n, 0.01), x0_mean=rng.standard_normal(n),
        x0_cov=spd(rng, 1, n, 0.1)[0])


def random_controller(seed=0, horizon=6, n=3, m=2, scale=0.3):
    rng = np.random.default_rng(seed)
    return gps.LinearGaussianController(scale * rng.standard_normal((horizon, m, n)),
                                        rng.standard_normal((horizon, m)), spd(rng, horizon, m))


def rollouts(model, controller, count, rng):
    """``count`` trajectories ``X (count, T + 1, n)``, ``U (count, T, m)`` drawn from the
    controller's trajectory distribution in the model."""
    horizon, n, m = model.horizon, model.state_dim, model.action_dim
    X = np.empty((count, horizon + 1, n))
    U = np.empty((count, horizon, m))
    X[:, 0] = rng.multivariate_normal(model.x0_mean, model.x0_cov, size=count)
    for t in range(horizon):
        U[:, t] = controller.act(t, X[:, t], rng)
        noise = rng.multivariate_normal(np.zeros(n), model.noise[t], size=count)
        X[:, t + 1] = X[:, t] @ model.A[t].T + U[:, t] @ model.B[t].T + model.c[t] + noise
    return X, U

