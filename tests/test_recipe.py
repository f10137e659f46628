import pytest

from complexndm_core import Config
from complexndm_core.data.baselines import persistence_metrics
from complexndm_core.readouts.experiment import data_info_for, prepare_data
from complexndm_core.training import recipe
from complexndm_core.training.loop import train
from complexndm_core.training.step import epoch_plan
from complexndm_core.training.timer import StepTimer


def test_learn_recipe_chooses_only_what_the_user_did_not_set():
    cfg = Config(epochs=3, batch_size=1024)
    p = recipe.plan(cfg, 9_626, "learn", user_set={"epochs"})
    assert p.config.epochs == 3 and p.batch == 2 and p.total_steps == 3 * (9_626 // 2) >= recipe.TARGET_STEPS
    assert p.config.peak_lr == pytest.approx(recipe.LR_16 / 8 ** 0.5) and p.config.scale_fu_init is True  # sqrt(2 / 16)
    assert set(p.chosen) == {"batch_size", "peak_lr", "scale_fu_init", "eigen_lr_scale", "short_epochs",
                             "exact_start", "loss_weights"}
    assert (p.config.exact_start, p.config.loss_weights) == (recipe.LEARN_START, recipe.LEARN_WEIGHTS) == \
        ("offset", "persistence_sqrt")
    assert "exact start offset" in p.describe() and "persistence_sqrt loss weights" in p.describe()
    own = recipe.plan(Config(exact_start="off", loss_weights="equal"), 9_626, "learn",
                      user_set={"exact_start", "loss_weights"})
    assert (own.config.exact_start, own.config.loss_weights) == ("off", "equal")
    assert "exact_start" not in own.chosen and "loss_weights" not in own.chosen
    assert p.warning is None and p.config.eigen_lr_scale == recipe.EIGEN_LR_SCALE
    assert (p.config.short_epochs, p.config.short_length) == (1, recipe.SHORT_LENGTH)
    kept = recipe.plan(cfg.replace(peak_lr=5e-3), 9_626, "learn", user_set={"epochs", "batch_size", "peak_lr"})
    assert (kept.config.batch_size, kept.config.peak_lr) == (1024, 5e-3) and kept.total_steps == 27
    assert "fewer than" in kept.warning
    paper = recipe.plan(cfg, 9_626, "paper")
    assert paper.config == cfg and paper.chosen == {}
    assert (paper.batch, paper.steps_per_epoch, paper.total_steps) == epoch_plan(9_626, 1024, 3)


def test_the_short_epoch_needs_a_second_epoch_and_a_window_twice_its_length():
    one = recipe.plan(Config(epochs=1), 9_626, "learn", user_set={"epochs"})
    short_window = recipe.plan(Config(estimation_length=12), 9_626, "learn", user_set={"estimation_length"})
    kept = recipe.plan(Config(short_epochs=0), 9_626, "learn", user_set={"short_epochs"})
    assert one.config.short_epochs == short_window.config.short_epochs == kept.config.short_epochs == 0
    assert "short_epochs" not in one.chosen and "short_epochs" not in kept.chosen
    own = recipe.plan(Config(short_length=16), 9_626, "learn", user_set={"short_length"})
    assert (own.config.short_epochs, own.config.short_length) == (2, 16)     # 5 epochs: min(2, 5 // 2)


@pytest.mark.parametrize("n, epochs", [(9_626, 3), (9_626, 10), (9_626, 300), (200_000, 300), (500, 1)])
def test_learn_batch_is_the_largest_power_of_two_with_enough_steps(n, epochs):
    b = recipe.learn_batch(n, epochs)
    assert b & (b - 1) == 0 and recipe.MIN_BATCH <= b <= recipe.MAX_BATCH
    enough = lambda batch: n * epochs / batch >= recipe.TARGET_STEPS
    assert enough(b) or b == recipe.MIN_BATCH
    assert b == recipe.MAX_BATCH or not enough(2 * b)
    assert recipe.learn_lr(b) <= recipe.MAX_LR and recipe.learn_lr(4 * recipe.LR_BATCH) == pytest.approx(2 * recipe.LR_16)


def test_a_rule_sets_the_steps_the_smallest_batch_and_the_weights():
    # a rule of its own: 1,800 steps from batch 16 with persistence weights, on Table II's bench windows
    rule = recipe.Rule(target_steps=1_800, min_batch=16, loss_weights="persistence")
    p = recipe.plan(Config(), 9_626, "learn", rule=rule)
    assert (p.batch, p.total_steps, p.config.loss_weights) == (16, 5 * (9_626 // 16), "persistence")
    assert p.config.peak_lr == pytest.approx(recipe.LR_16) and "[16, 1024] with >= 1,800 steps" in p.describe()
    assert recipe.learn_batch(100_000, 5, rule) == 256 and recipe.learn_batch(100_000, 5) == 32
    assert recipe.learn_batch(500, 1, rule) == 16 and recipe.learn_batch(1, 1) == 1     # never above the windows
    given = recipe.plan(Config(loss_weights="equal"), 9_626, "learn", user_set={"loss_weights"}, rule=rule)
    assert given.config.loss_weights == "equal" and "loss_weights" not in given.chosen


def test_bad_recipe_is_one_clear_error():
    with pytest.raises(ValueError, match="recipe must be one of learn, paper"):
        recipe.plan(Config(), 100, "fast")


def test_a_short_learn_budget_lowers_validation_rmse_within_its_first_epochs():
    # Two epochs over 3,000 windows of L = 32: the learn recipe plans 3,000 steps of batch 2, the paper's
    # recipe (batch 1024, lr 2e-4) 4 steps that stay near 81 K.
    info = data_info_for("synthetic", bench_seed=0, bench_hours=12.0)
    base = Config(epochs=2, num_samples=3000, estimation_length=32, snapshot_every=1000, mode="serial")
    ds = prepare_data(base, info)
    pers = persistence_metrics(ds.val, base.prediction_length, base.estimation_length)["test_rmse_K"]
    val = {}
    for name in recipe.RECIPES:
        p = recipe.plan(base, ds.train.num_windows, name, user_set={"epochs"})
        val[name] = [h["val_rmse_K"] for h in train(p.config, ds, progress=False).history]
    assert val["learn"][-1] < 0.1 * val["paper"][-1], (val, pers)
    assert val["learn"][-1] < 0.85 * val["learn"][0] and val["learn"][-1] < 4 * pers, (val, pers)


def test_the_step_timer_times_whole_window_steps_only(monkeypatch):
    import time

    clock = iter([10.0, 10.3])                  # at the end of the call that reaches after + 1, and 5 steps on
    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    got = []
    plan = recipe.plan(Config(epochs=2, num_samples=320), 320, "learn", user_set={"epochs"})
    assert plan.whole_window_start() == plan.steps_per_epoch == 160 and plan.config.short_epochs == 1
    timer = StepTimer(got.append, timed=3, after=plan.whole_window_start())
    calls = [range(1, 100), range(100, 162), range(162, 164), range(164, 167), range(167, 321)]   # steps of each call
    for steps in calls:
        timer.on_steps([{"step": step} for step in steps])
        assert len(got) == (steps[-1] >= 166)
    assert got == [pytest.approx(60.0)]         # 0.3 s over the 5 steps 162-166 (of the last two calls)
