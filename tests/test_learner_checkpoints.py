"""Checkpoints name the learner that built their members: another learner's file is never loaded into MOPPO networks."""

import argparse

import numpy as np
import pytest
import torch
from tiny_learner import LinearGaussian, TinyEMOS, TinyLearner

from emos_plugin import EMOS
from emos_plugin import persistence as P
from emos_plugin.cliargs import check_resume
from emos_plugin.inference import Population

ENV = "mo-hopper-2d-v4"
KW = dict(seed=3, pop_size=3, num_envs=2, steps_per_iteration=32, warmup_iterations=1, evolutionary_iterations=1,
          num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)
REF = np.array([-100.0, -100.0])


def _warmed_up(cls):
    agent = cls(ENV, **KW)
    agent.train(agent.warmup_steps_needed(), ref_point=REF)  # warm-up only: the archive holds evaluated members
    return agent


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    agent = _warmed_up(TinyEMOS)
    return agent, agent.save(tmp_path_factory.mktemp("tiny") / "latest.pt")


@pytest.fixture(scope="module")
def default(tmp_path_factory):
    agent = _warmed_up(EMOS)
    return agent, agent.save(tmp_path_factory.mktemp("default") / "latest.pt")


class Counting(EMOS):
    """EMOS's own learner (no make_learner of its own); counts its constructions."""

    built = 0

    def __init__(self, *args, **kwargs):
        Counting.built += 1
        super().__init__(*args, **kwargs)


class TinyChild(TinyEMOS):
    """Keeps TinyEMOS's make_learner."""


def _flat(net):
    return torch.cat([p.detach().flatten() for p in net.parameters()])


def test_the_class_of_the_hook_is_recorded():
    assert P.learner_source(EMOS) == P.DEFAULT_LEARNER == "emos_plugin.emos:EMOS"
    assert P.learner_source(Counting) == P.DEFAULT_LEARNER  # a subclass keeping the hook builds MOPPO members
    assert P.learner_source(TinyEMOS) == "tiny_learner:TinyEMOS"
    assert P.learner_source(TinyChild) == "tiny_learner:TinyEMOS"  # the class that defines the hook, not the run's


def test_the_payload_names_its_learner(tiny, default):
    assert P.read_checkpoint(tiny[1])["make_learner"] == "tiny_learner:TinyEMOS"
    assert P.read_checkpoint(default[1])["make_learner"] == "emos_plugin.emos:EMOS"
    assert P.recorded_learner({}) == P.DEFAULT_LEARNER  # a payload without the entry: the default
    with pytest.raises(P.CheckpointError, match="make_learner: expected a string, found a number"):
        P.recorded_learner({"make_learner": 3})


def test_a_script_class_matches_its_module_by_name_only():
    P.check_learner({"make_learner": "__main__:TinyEMOS"}, "tiny_learner:TinyEMOS")  # written by the script itself
    P.check_learner({"make_learner": "tiny_learner:TinyEMOS"}, "__main__:TinyEMOS")  # loaded by a script
    for stored, mine in (("__main__:Other", "tiny_learner:TinyEMOS"), ("a:TinyEMOS", "b:TinyEMOS"),
                         ("__main__:TinyEMOS", P.DEFAULT_LEARNER)):
        with pytest.raises(P.CheckpointError, match=f"built by {stored}.make_learner, but {mine} builds them"):
            P.check_learner({"make_learner": stored}, mine)


def test_plain_emos_refuses_another_learners_checkpoint_before_building_anything(tiny):
    before = tiny[1].read_bytes()
    Counting.built = 0
    for cls, loader in ((EMOS, "emos_plugin.emos:EMOS"), (Counting, "test_learner_checkpoints:Counting")):
        with pytest.raises(ValueError) as err:
            cls.load(tiny[1])
        text = str(err.value)
        assert isinstance(err.value, P.CheckpointError)
        assert "built by tiny_learner:TinyEMOS.make_learner" in text and f"but {loader} builds them" in text
        assert "load it with the class that wrote it (TinyEMOS.load(path)" in text
    assert Counting.built == 0  # refused before the class was built (no env, no network)
    assert tiny[1].read_bytes() == before


def test_another_learners_checkpoint_loads_with_its_own_class(tiny):
    agent, path = tiny
    assert len(agent.archive.individuals) >= 1
    loaded = TinyEMOS.load(path)
    assert all(isinstance(a, TinyLearner) for a in loaded.agents)
    for a, b in zip(agent.members, loaded.members):
        assert isinstance(b.network, LinearGaussian) and torch.equal(_flat(a.network), _flat(b.network))
    obs = np.random.default_rng(0).normal(size=agent.observation_shape[0])
    assert len(loaded.archive.individuals) == len(agent.archive.individuals)
    for pa, pb in zip(agent.archive.individuals, loaded.archive.individuals):
        assert isinstance(pb.network, LinearGaussian) and pb.network is not loaded.members[0].network
        assert np.array_equal(pa.eval(obs), pb.eval(obs))
    assert TinyChild.load(path).generation == agent.generation  # a subclass keeping the hook loads it too


def test_resume_into_another_learner_is_refused_and_leaves_the_folder(tiny):
    folder = tiny[1].parent
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    agent = EMOS(ENV, **KW)
    with pytest.raises(P.CheckpointError, match=r"built by tiny_learner:TinyEMOS\.make_learner, but emos_plugin"):
        agent.train(10**6, ref_point=REF, checkpoint_dir=folder, resume=True)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert agent.global_step == 0


def test_the_command_line_refuses_to_resume_another_learner(tiny):
    with pytest.raises(ValueError, match=r"^--resume: .*TinyEMOS\.make_learner, but emos train builds them"):
        check_resume(P.read_checkpoint(tiny[1]), argparse.Namespace(), {}, allow_changes=True)


@pytest.mark.parametrize("members", ["archive", "population"])
def test_population_refuses_another_learners_checkpoint(tiny, members):
    before = tiny[1].read_bytes()
    with pytest.raises(ValueError, match=r"built by tiny_learner:TinyEMOS\.make_learner; Population.from_checkpoint "
                                         r"rebuilds only MOPPO's networks .*Population.from_emos\(TinyEMOS.load"):
        Population.from_checkpoint(tiny[1], members=members)
    with pytest.raises(P.CheckpointError, match="rebuilds only MOPPO's networks"):
        Population.from_checkpoint(P.read_checkpoint(tiny[1]), members=members)
    assert tiny[1].read_bytes() == before
    assert len(Population.from_emos(TinyEMOS.load(tiny[1]), members)) >= 1  # what the message says to do


def _same_policies(a, b, obs):
    return len(a) == len(b) >= 1 and all(np.array_equal(x.eval(obs), y.eval(obs)) for x, y in zip(a, b))


def test_a_default_checkpoint_loads_everywhere(default):
    agent, path = default
    obs = np.random.default_rng(1).normal(size=agent.observation_shape[0])
    for cls in (EMOS, Counting):
        loaded = cls.load(path)
        assert all(torch.equal(_flat(a.network), _flat(b.network)) for a, b in zip(agent.members, loaded.members))
        assert _same_policies(agent.archive.individuals, loaded.archive.individuals, obs)
    with pytest.raises(P.CheckpointError, match=r"built by emos_plugin\.emos:EMOS\.make_learner, but tiny_learner"):
        TinyEMOS.load(path)
    pop = Population.from_checkpoint(path, members="population")
    assert np.array_equal(pop.evaluations, agent.evaluations)
    assert len(Population.from_checkpoint(path)) == len(agent.archive.individuals)


def test_a_checkpoint_without_the_entry_reads_as_the_default_learner(default, tmp_path):
    agent, path = default
    old = P.read_checkpoint(path)
    del old["make_learner"]
    P.atomic_torch_save(P.seal(old), tmp_path / "old.pt")  # sealed as written before the entry existed
    assert "make_learner" not in P.read_checkpoint(tmp_path / "old.pt")
    loaded = EMOS.load(tmp_path / "old.pt")
    assert all(torch.equal(_flat(a.network), _flat(b.network)) for a, b in zip(agent.members, loaded.members))
    assert len(Population.from_checkpoint(tmp_path / "old.pt")) == len(agent.archive.individuals)
    with pytest.raises(P.CheckpointError, match=r"built by emos_plugin\.emos:EMOS\.make_learner"):
        TinyEMOS.load(tmp_path / "old.pt")
