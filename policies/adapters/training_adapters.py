"""Behaviour cloning of the multi-task adapter policy (``cortexmt-train --agent adapters``).

Where frames are encoded, batches are short runs of consecutive samples (``chunk``, 8 by
default): neighbours share two of their three frames, so each distinct frame of a batch is
encoded once (:meth:`AdaptersPolicy.act_on_samples`); where encoder outputs are cached,
samples are i.i.d. by default (sharing buys nothing there, and runs of one episode narrow
what the policy's BatchNorm normalises over). While the encoder's outputs are fixed (no
middle adapter, or the warm-up that holds them at the identity) they are computed once for
the whole dataset and steps read them. Randomness of step ``s`` in epoch ``k`` depends only
on ``(seed, k, s)``; a checkpoint (weights, optimiser, epoch) is written after every epoch,
and the state of the epoch under way every ``checkpoint_every`` steps (an epoch of full steps
through the encoder takes tens of minutes on a CPU), so a run resumed after an interruption
ends where an uninterrupted one would. Every ``val_every`` epochs the
epoch's checkpoint is scored on validation seeds by the harness and the best is kept as
``best.safetensors``. Under ``torchrun`` each process trains on its share of every global
batch (:mod:`~cortexmt.policies.imitation.distributed`) and rank 0 alone writes, logs and
validates.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from cortexmt.catalogue import CATALOGUE
from cortexmt.policies.adapters.configuration_adapters import AdaptersTrainConfig
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.encoders import EncoderOutput, make_encoder
from cortexmt.policies.imitation.batches import ChunkSampler
from cortexmt.policies.imitation.distributed import SINGLE_PROCESS, Runtime, StepForward
from cortexmt.policies.imitation.features import encode_frames_once, encode_prefix_once
from cortexmt.policies.imitation.objective import imitation_step
from cortexmt.policies.imitation.policy_files import (
    load_policy,
    load_trained_tensors,
    read_metadata,
    save_policy,
    trained_observation,
)
from cortexmt.policies.imitation.training import (
    PARTIAL_FILE,
    STATE_FILE,
    PartialEpoch,
    TrainingError,
    changed_fields,
    check_resumed_amp,
    epoch_file,
    load_optimiser,
    optimiser_tensors,
    read_partial_epoch,
    restore_optimiser,
    run_epochs,
    run_log,
    save_optimiser,
    save_partial_epoch,
    saved_run,
    score_on_validation_seeds,
    tasks_mean,
)
from cortexmt.provenance import git_commit


def embedding_rows(tasks: Sequence[str]) -> np.ndarray:
    """Task-embedding row of each task position in ``tasks`` (DemoWindows numbers tasks by
    position; the rows are the tasks' indices among the 12 known tasks, whatever subset is
    trained)."""
    return np.array([CATALOGUE.index(task) for task in tasks])


def build_policy(config: AdaptersTrainConfig, encoder=None) -> AdaptersPolicy:
    model_config = config.model_config()
    torch.manual_seed(config.seed)
    encoder = encoder or make_encoder(model_config.encoder)
    return AdaptersPolicy(model_config, encoder)


def parameter_groups(policy: AdaptersPolicy, config: AdaptersTrainConfig) -> list:
    """The trained parameters, the middle adapters in a group of their own when
    ``middle_lr`` is set (one group otherwise, in the model's order)."""
    trained = [p for p in policy.parameters() if p.requires_grad]
    if config.middle_lr is None or policy.middle is None:
        return trained
    middle = {id(p) for p in policy.middle.parameters()}
    return [
        {"params": [p for p in trained if id(p) not in middle]},
        {"params": [p for p in trained if id(p) in middle], "lr": config.middle_lr},
    ]


#: Steps between saves of an epoch under way: ~2 min of full steps on the 2-core CPU.
DEFAULT_CHECKPOINT_EVERY = 200


class AdaptersTrainer:
    def __init__(
        self,
        config: AdaptersTrainConfig,
        data,
        workdir: Path,
        encoder=None,
        feature_store: Path | None = None,
        runtime: Runtime = SINGLE_PROCESS,
        checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    ) -> None:
        """``feature_store``: a folder that keeps the frozen encoder's outputs on the
        dataset's frames for later runs (:func:`~cortexmt.policies.imitation.features.stored`);
        ``runtime``: device, precision and this process's share of a data-parallel run;
        ``checkpoint_every``: steps between saves of the epoch under way (0: none)."""
        if checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be >= 0 steps, got {checkpoint_every}")
        self.config, self.data, self.workdir = config, data, workdir
        self.checkpoint_every = checkpoint_every
        self._resume_at: tuple[int, list[float]] | None = None  # (step, losses) of a cut epoch
        self.feature_store, self.runtime = feature_store, runtime
        runtime.check_global_batch(config.batch_size)
        workdir.mkdir(parents=True, exist_ok=True)
        self.embedding_rows = embedding_rows(config.tasks)
        self.policy = build_policy(config, encoder).to(runtime.device)
        runtime.global_batch_norm(self.policy)
        self.optimizer = torch.optim.Adam(parameter_groups(self.policy, config), lr=config.lr)
        self.scaler = runtime.grad_scaler()
        self._parallel: tuple[bool, torch.nn.Module] | None = None
        #: The global batch's loss at each step of the last epoch.
        self.step_losses: list[float] = []
        self._make_samplers()
        self.epoch = 0
        self._cache: EncoderOutput | None = None
        self._prefix: torch.Tensor | None = None
        middle = self.policy.middle
        if config.warmup_epochs and middle and not all(a.is_identity for a in middle):
            raise TrainingError("warmup_epochs needs middle adapters that start as the identity")

    def _make_samplers(self) -> None:
        """One sampler for epochs on cached encoder outputs, one for epochs that encode."""
        config, data = self.config, self.data
        self.samplers = {
            cached: ChunkSampler(data.windows, chunk, data.task_positions, config.task_weighting)
            for cached, chunk in ((True, config.cached_chunk()), (False, config.encoded_chunk()))
        }

    def _start_from(self, path: Path) -> None:
        """Takes the weights of ``path``'s policy, of the same preset or of the same one
        without middle adapters: the added adapters start as the identity, so the run begins
        from exactly the policy it was given (row (d) from a trained (b), (f) from a trained
        ``c-top-only``)."""
        policy, _ = load_policy(path, AdaptersPolicy, encoder=self.policy.encoder)
        theirs, ours = policy.config.to_dict(), self.policy.config.to_dict()
        changed = sorted(k for k in ours if theirs[k] != ours[k])
        adds_middle = (
            set(changed) <= {"middle", "adapted_blocks", "zero_init_middle"}
            and theirs["middle"] == "none"
            and self.policy.middle is not None
            and all(a.is_identity for a in self.policy.middle)
        )
        if changed and not adds_middle:
            raise TrainingError(
                f"{path} holds a policy with other {', '.join(changed)} than preset "
                f"{self.config.preset!r} (a checkpoint of the same preset, or of one without "
                "middle adapters, was expected)"
            )
        missing, unexpected = self.policy.load_state_dict(policy.state_dict(), strict=not changed)
        if unexpected or any(not key.startswith("middle.") for key in missing):
            raise TrainingError(f"{path}: weights do not fit: {unexpected or missing}")

    def uses_cache(self) -> bool:
        """Whether this epoch's encoder outputs are fixed (no middle adapter, or warm-up)."""
        return self.policy.middle is None or self.epoch < self.config.warmup_epochs

    def cache(self, progress: bool = True) -> EncoderOutput | None:
        if not self.uses_cache():
            self._cache = None  # warm-up over: free the memory
            return None
        if self._cache is None:
            with self.runtime.main_first():  # the others read what rank 0 stored
                self._cache = encode_frames_once(
                    self.policy.encoder,
                    self.data.frames,
                    progress=progress,
                    store=self.feature_store,
                )
        return self._cache

    def prefix(self, progress: bool = True) -> torch.Tensor | None:
        """The cached tokens entering the first adapted block, once the middle adapters
        train and some blocks before them are frozen (``adapted_blocks`` below the depth)."""
        if self.uses_cache() or self.policy.first_adapted == 0:
            return None
        if self._prefix is None:
            with self.runtime.main_first():
                self._prefix = encode_prefix_once(
                    self.policy.encoder,
                    self.data.frames,
                    self.policy.first_adapted,
                    self.config.prefix_dtype,
                    progress=progress,
                    store=self.feature_store,
                )
        return self._prefix

    @property
    def steps_per_epoch(self) -> int:
        return self.config.steps_per_epoch or max(1, len(self.data) // self.config.batch_size)

    def state_path(self) -> Path:
        return self.workdir / STATE_FILE

    def save(self) -> Path:
        checkpoint = save_policy(
            epoch_file(self.workdir, self.epoch),
            self.policy,
            {
                "epoch": self.epoch,
                "demos": self.data.demo_counts,
                "train": asdict(self.config),
                "commit": git_commit(),
                "runtime": self.runtime.record(),
            },
            self.data.observation,
        )
        save_optimiser(
            self.state_path(), self.optimizer, self.epoch, asdict(self.config), self.scaler
        )
        self.partial_path().unlink(missing_ok=True)  # the epoch it held is this one
        return checkpoint

    def partial_path(self) -> Path:
        return self.workdir / PARTIAL_FILE

    def _save_partial(self, step: int, losses: list[float]) -> None:
        save_partial_epoch(
            self.partial_path(),
            PartialEpoch(
                epoch=self.epoch,
                step=step,
                losses=losses,
                config=asdict(self.config),
                observation=asdict(self.data.observation),
                policy=self.policy.trainable_state_dict(),
                optimiser=optimiser_tensors(self.optimizer, self.scaler),
            ),
        )

    def resume_partial_epoch(self) -> bool:
        """Takes up the epoch under way where its last save left it (True), if the work
        folder holds one of this run's current epoch; one left by an epoch that then
        finished is ignored."""
        if not self.partial_path().exists():
            return False
        partial = read_partial_epoch(self.partial_path())
        if partial.epoch != self.epoch:
            return False
        changed = changed_fields(asdict(self.config), partial.config, asdict(AdaptersTrainConfig()))
        if partial.observation != asdict(self.data.observation):
            changed.append("observation scale")
        if changed or partial.step >= self.steps_per_epoch:
            what = ", ".join(changed) or f"steps per epoch than its {partial.step} taken"
            raise TrainingError(
                f"{self.partial_path()} holds an epoch of a run with other {what}; "
                "use a new --workdir"
            )
        load_trained_tensors(self.policy, partial.policy, self.partial_path())
        restore_optimiser(self.optimizer, *partial.optimiser, self.scaler)
        self._resume_at = (partial.step, list(partial.losses))
        return True

    def resume_or_start(self) -> bool:
        """Continues the work folder's run (True) or starts one, from ``init_from`` when
        given (False). A resumed run never rereads ``init_from``: its own epochs replaced it,
        and the file may be gone. Every rank must find the same run."""
        resumed = self.resume()
        cut_short = self.resume_partial_epoch()
        if not resumed and not cut_short and self.config.init_from:
            self._start_from(Path(self.config.init_from))
        step = self._resume_at[0] if self._resume_at else 0
        self.runtime.same_on_every_rank(
            (self.epoch, step),
            f"the epoch and step of the run in {self.workdir} (a folder every rank must see)",
        )
        if cut_short and self.runtime.is_main:
            print(f"resuming epoch {self.epoch + 1} after step {step} from {self.partial_path()}")
        return resumed

    def resume(self) -> bool:
        """Continues the run in ``workdir``, if any. A run may be extended (more ``epochs``);
        any other change of configuration is refused, naming the fields."""
        if not self.state_path().exists():
            return False
        epoch, saved = saved_run(self.state_path())
        if self.config.chunk is None and saved.get("chunk") is not None:
            # A run started with a chunk (runs from before the default became per-epoch
            # saved it) keeps it when the rerun leaves --chunk unset.
            self.config = replace(self.config, chunk=saved["chunk"])
            self._make_samplers()
        changed = changed_fields(asdict(self.config), saved, asdict(AdaptersTrainConfig()))
        if changed:
            raise TrainingError(
                f"{self.workdir} holds a run with other {', '.join(changed)}; use a new --workdir"
            )
        metadata = read_metadata(epoch_file(self.workdir, epoch))
        trained = trained_observation(metadata)
        if trained != self.data.observation:
            raise TrainingError(
                f"{self.workdir} holds a run on frames at {trained}, these datasets are at "
                f"{self.data.observation}; use a new --workdir"
            )
        check_resumed_amp(self.workdir, metadata, self.runtime.amp)
        load_optimiser(self.state_path(), self.optimizer, self.scaler)
        policy, _ = load_policy(
            epoch_file(self.workdir, epoch), AdaptersPolicy, encoder=self.policy.encoder
        )
        self.policy.load_state_dict(policy.state_dict())
        self.epoch = epoch
        return True

    def predict(self, index, cache, prefix) -> torch.Tensor:
        """The actions of samples ``index``: a step's forward, the one DDP wraps."""
        rows = self.embedding_rows[self.data.task_positions[index]]
        embedding = self.policy.task_embedding(torch.from_numpy(rows).to(self.runtime.device))
        return self.policy.act_on_samples(self.data, index, embedding, cache, prefix)

    def _step_forward(self, cached: bool) -> torch.nn.Module:
        """:meth:`predict` as a module, in DDP under several processes: one per phase, since
        in cached epochs the middle adapters take no part (built again when warm-up ends)."""
        if self._parallel is None or self._parallel[0] != cached:
            self._parallel = None  # the previous phase's DDP goes first
            unused = cached and self.policy.middle is not None
            forward = StepForward(self.policy, self.predict)
            self._parallel = (cached, self.runtime.data_parallel(forward, find_unused=unused))
        return self._parallel[1]

    def train_epoch(self, progress: bool = True) -> float:
        from tqdm import tqdm

        cache = self.cache(progress)
        prefix = self.prefix(progress)
        sampler = self.samplers[cache is not None]
        forward = self._step_forward(cache is not None)
        self.policy.train()
        if self.config.freeze_norm and cache is None:
            for module in self.policy.modules():
                if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                    module.eval()
        first, losses = self._resume_at or (0, [])
        self._resume_at = None
        steps = self.steps_per_epoch
        for step in tqdm(
            range(first, steps),
            desc=f"epoch {self.epoch + 1}/{self.config.epochs}",
            unit="step",
            initial=first,
            total=steps,
            disable=not progress,
        ):
            generator = np.random.default_rng([self.config.seed, self.epoch, step])
            batch = sampler.batch(self.config.batch_size, generator)  # the same on every rank
            index = self.runtime.shard(batch)
            with self.runtime.autocast():
                predicted = forward(index, cache, prefix)
            losses.append(
                imitation_step(self.optimizer, predicted, self.data, index, batch, self.scaler)
            )
            taken = step + 1
            if self.checkpoint_every and taken % self.checkpoint_every == 0 and taken < steps:
                # The global batch's losses: what a resumed epoch starts from on every rank.
                losses = self.runtime.mean_over_ranks(losses)
                if self.runtime.is_main:
                    self._save_partial(taken, losses)
        self.step_losses = self.runtime.mean_over_ranks(losses)
        self.epoch += 1
        return float(np.mean(self.step_losses))


def train_adapters(
    config: AdaptersTrainConfig,
    data,
    workdir: Path,
    progress: bool = True,
    encoder=None,
    feature_store: Path | None = None,
    runtime: Runtime = SINGLE_PROCESS,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
) -> Path:
    """Trains (or resumes, or extends) the run in ``workdir``; returns ``best.safetensors``."""
    trainer = AdaptersTrainer(
        config, data, workdir, encoder, feature_store, runtime, checkpoint_every
    )
    return run_epochs(trainer, _validate_if_due, progress)


def _validate_if_due(trainer: AdaptersTrainer, row: dict) -> dict:
    """Scores the trainer's epoch on validation seeds when it is due and ``row`` (its log
    record) has no score yet; returns the row, with the score when one was added. After an
    interruption during validation this is what scores the epoch on resume (the harness
    resumes its own journal)."""
    epoch, config = trainer.epoch, trainer.config
    due = epoch % config.val_every == 0 or epoch == config.epochs
    if not due or row.get("val_tasks_avg"):
        return row
    results = score_on_validation_seeds(
        "adapters",
        epoch_file(trainer.workdir, epoch),
        config.tasks,
        config.val_episodes,
        trainer.workdir / f"val-epoch{epoch:03d}.json",
        trainer.data.observation,
        trainer.runtime.threads,
    )
    row = {**row, "val_tasks_avg": round(tasks_mean(results), 3)}
    run_log(trainer.workdir).add(row)
    return row
