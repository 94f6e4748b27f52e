"""BipedEnv's checkpoint of its dynamic state: every device array that carries over from one step to the next.

The keys name where each array lives: `env.<attribute>` (warp_biped/env_buffers.py), `sim.<attribute>`,
`state_0.`, `state_1.`, `control.` (the Simulator's Newton state), `model.` (the randomized model fields),
`mjw.` (the solver's own state, `Simulator.solver_state`), `heights.` (the height sampler's outputs).
"""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from warp_biped.kernels import rewards


class EnvCheckpoint:
    """BipedEnv's state_dict / load_state_dict (a mixin)."""

    _STEP_OUTPUTS = ("termination_cause_wp",)
    _MODEL_FIELDS = ("body_mass", "body_inv_mass", "body_com", "body_inertia", "body_inv_inertia", "shape_material_mu")

    #: state arrays newer than some saved states (resume checkpoints of earlier versions), restored when present
    _STATE_ADDED_LATER = ("env.next_force_wp", "sim.contact_force_mean_wp", "sim.contact_force_peak_wp")
    #: per-term arrays, columns in REWARD_TERMS order, which grows only at its end: a state saved with fewer terms
    #: loads with the newer terms at 0
    _STATE_PER_TERM = ("env.terms_wp", "env.episode_sums_wp")

    def _state_arrays(self) -> dict:
        """Every device array that carries state from one step to the next (env, simulator, solver)."""
        sim = self.sim
        # termination_cause is written by every step before anything reads it, and checkpoints written before it
        # existed must still resume: not state
        arrays = {
            f"env.{k}": v for k, v in vars(self).items() if isinstance(v, wp.array) and k not in self._STEP_OUTPUTS
        }
        for prefix, obj in (("state_0", sim.state_0), ("state_1", sim.state_1), ("control", sim.control)):
            arrays.update({f"{prefix}.{k}": v for k, v in vars(obj).items() if isinstance(v, wp.array)})
        arrays.update({f"sim.{k}": v for k, v in vars(sim).items() if isinstance(v, wp.array)})
        arrays.update({f"model.{k}": getattr(sim.model, k) for k in self._MODEL_FIELDS})
        arrays["model.solref"] = self._solref
        arrays["sensor.total_force"] = sim.contact_sensor.total_force
        arrays["heights.scan_out"] = self.heights.scan_out
        arrays["heights.base_height_out"] = self.heights.base_height_out
        arrays.update({f"mjw.{k}": v for k, v in sim.solver_state().items()})
        return arrays

    def state_dict(self) -> dict:
        """A copy of the env's full dynamic state (host numpy arrays), for checkpoints: restoring it continues
        the same episodes, randomized properties and RNG streams."""
        out = {k: v.numpy().copy() for k, v in self._state_arrays().items()}  # .numpy() is a view on CPU: copy
        out["host_steps"] = self._host_steps
        out["episode_log"] = dict(zip(rewards.REWARD_TERMS, self._episode_means.tolist()))
        if self.terrain is not None:
            out["curriculum_levels"] = self.terrain.curriculum.levels.cpu().numpy().copy()
            out["curriculum_origins"] = self.terrain.curriculum.env_origins.cpu().numpy().copy()
        return out

    def load_state_dict(self, state: dict) -> None:
        arrays = self._state_arrays()
        for k in self._STATE_ADDED_LATER:  # a state saved before the array existed: it keeps its reset value
            if k not in state:
                arrays.pop(k)
        missing = [k for k in arrays if k not in state]
        if missing:
            raise ValueError(f"env state is missing {missing[:5]}{'...' if len(missing) > 5 else ''}")
        for k, a in arrays.items():
            v = np.asarray(state[k])
            if k in self._STATE_PER_TERM and v.ndim == 2 and v.shape[0] == a.shape[0] and v.shape[1] < a.shape[1]:
                v = np.concatenate([v, np.zeros((v.shape[0], a.shape[1] - v.shape[1]), v.dtype)], axis=1)
            if v.shape != a.numpy().shape:
                raise ValueError(f"env state {k!r} has shape {v.shape}, this env needs {a.numpy().shape}")
            a.assign(wp.array(v, dtype=a.dtype, device=a.device))
        self._host_steps = int(state["host_steps"])
        old = dict(zip(rewards.REWARD_TERMS, self._episode_means.tolist()))  # terms a saved state lacks keep theirs
        self._episode_means = torch.tensor([state["episode_log"].get(k, old[k]) for k in rewards.REWARD_TERMS],
                                           dtype=torch.float32, device=self.device)
        if self.terrain is not None:
            self.terrain.curriculum.levels.copy_(torch.as_tensor(state["curriculum_levels"]))
            self.terrain.curriculum.env_origins.copy_(torch.as_tensor(state["curriculum_origins"]))
            self.terrain._origins.copy_(self.terrain.curriculum.env_origins)
        self.sim.notify_model_changed("all")  # Newton's model equals what MuJoCo had (see _apply_properties)

    def resume_curriculum(self, counts) -> None:
        """Levels drawn from a checkpoint's `TerrainCurriculum.level_counts` (a resume without the env state), then
        every world reset onto its new tile."""
        if self.terrain is None:
            raise ValueError("resume_curriculum: this env has no terrain grid (terrain 'plane')")
        self.terrain.set_levels(counts=counts)
        self._update_rear_calf_limits()
        self.reset()
