"""FractionalTSRegressor: scikit-learn manners over identify."""

from __future__ import annotations

import pytest

from torchfuzzy import (
    FractionalTSRegressor,
    NotFittedError,
    Settings,
)

from .ident_helpers import (
    SMALL,
)


# -- the scikit-learn style wrapper --------------------------------------------------------------
def test_regressor_wrapper(data):
    u, y = data
    reg = FractionalTSRegressor(**SMALL, rules=2, max_iter=2, sim_max_iter=1)
    assert reg.get_params()["rules"] == 2
    for call in (lambda: reg.predict(u, y), lambda: reg.simulate(u), lambda: reg.score(u, y)):
        with pytest.raises(NotFittedError, match="not fitted"):
            call()
    assert not any(k.endswith("_") for k in vars(reg))
    assert reg.fit(u, y) is reg
    assert {"model_", "history_", "alpha_", "alpha_se_", "n_rules_"} <= set(vars(reg))
    assert reg.n_rules_ == 2 and isinstance(reg.alpha_, float) and 0 < reg.alpha_ < 1.5
    assert reg.alpha_ == float(reg.model_.alpha.detach())
    assert reg.alpha_se_ == reg.history_.alpha_uncertainty["se"] and reg.alpha_se_ > 0
    k0 = reg.model_.max_lag
    assert reg.predict(u, y).shape == (1, 200 - k0, 1)
    assert reg.simulate(u[k0:], y[:k0], u[:k0]).shape == (1, 200 - k0, 1)
    assert reg.simulate(u).shape == (1, 200, 1)
    for mode in ("prediction", "simulation"):
        score = reg.score(u, y, mode=mode)
        assert isinstance(score, float) and 0.0 < score <= 100.0
    assert reg.score(u, y, mode="prediction") > reg.score(u, y) - 50
    with pytest.raises(ValueError, match="unknown mode"):
        reg.score(u, y, mode="free")




def test_regressor_params_follow_the_settings_declaration():
    reg = FractionalTSRegressor(na=4, rules=2)
    params = reg.get_params(deep=True)
    assert params["na"] == 4 and params["rules"] == 2 and params["nb"] == Settings().nb
    assert reg.set_params(nb=5, max_iter=0) is reg
    assert reg.get_params()["nb"] == 5
    with pytest.raises(ValueError, match=r"invalid parameter 'nbb'.*valid names are na, nb"):
        reg.set_params(nbb=1)
    with pytest.raises(TypeError, match="unknown parameter"):
        FractionalTSRegressor(max_iters=1)
    # what scikit-learn's clone does: rebuild from get_params
    clone = type(reg)(**reg.get_params())
    assert clone.get_params() == reg.get_params()
