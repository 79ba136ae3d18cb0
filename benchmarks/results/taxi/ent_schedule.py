"""How the vanilla runs of this folder were made, before the trainer had ``ent_decay_steps``.

Our PPO, unchanged, with ``ent_coef`` going linearly from ENT0 to ENT1 over the first
DECAY env steps (then ENT1): a subclass swaps the config's ``ent_coef`` for each update.
Everything else (rollouts, solve check, run directory) is the trainer's own.

    python benchmarks/results/taxi/ent_schedule.py OUT SEED STEPS ENT0 ENT1 DECAY [key=value ...]
    python benchmarks/results/taxi/ent_schedule.py runs/taxi/v-s0 0 1500000 0.05 0.0 800000 \
        norm_adv=false normalize_reward=true
    # SHIRE: add intuition=intuitions/taxi.intuit

The trainer now has the same schedule as ``ent_decay_steps`` (``ent_coef * max(0, 1 -
global_step / N)``, commit 1727c1b) and the Taxi preset uses it, so today this is
``shire train --env Taxi-v4 --stop-on-solve``. This script switches the trainer's own decay
off (``ent_decay_steps = None``) so that the schedule is not applied twice.
"""
import sys
import tomllib

from shire_dsl.ppo.algorithm import PPO
from shire_dsl.ppo.config import resolve_config
from shire_dsl.ppo.run import Run

out, seed, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
e0, e1, decay = float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
ov = dict(total_steps=steps, seed=seed, stop_on_solve=True, checkpoint_every=0)
try:  # the trainer's own decay, where it exists, would apply the schedule a second time
    from shire_dsl.ppo.config import FIELDS
    if "ent_decay_steps" in FIELDS:
        ov["ent_decay_steps"] = None
except ImportError:
    pass
for kv in sys.argv[7:]:
    k, _, v = kv.partition("=")
    try:
        ov[k] = tomllib.loads(f"v = {v}")["v"]
    except tomllib.TOMLDecodeError:
        ov[k] = v
aux = None
if "intuition" in ov:
    import shire_dsl
    aux = shire_dsl.load(ov["intuition"])
cfg = resolve_config("Taxi-v4", overrides=ov)


class EntScheduledPPO(PPO):
    def update(self, *args, **kw):
        ent = e0 + (e1 - e0) * min(1.0, self.global_step / decay)
        orig = self.config
        self.config = orig.model_copy(update={"ent_coef": ent})
        try:
            return super().update(*args, **kw)
        finally:
            self.config = orig


class EntScheduledRun(Run):
    algorithm = EntScheduledPPO


r = EntScheduledRun(cfg, aux=aux, run_dir=out, progress=True).run().result
print("RESULT", r["solved"], r["steps_to_solve"], r["solve_checks"], r["final_eval"])
