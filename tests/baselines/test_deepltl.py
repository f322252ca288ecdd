"""The DeepLTL baseline: the DFA from progression and its reach-avoid sequences, the curriculum,
the sequence transform, the sequence encoder, the value-based choice and the training recipe."""

import itertools
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_stl.envs import ZoneEnv
from torchrl_stl.ltl import finite_trace_holds, parse
from torchrl_stl.ltl.automaton import DFA, NotCoSafeError, ReachAvoidStep, check_cosafe, seq_str, zero_or_one
from torchrl_stl.ltl.curriculum import (
    NULL,
    Curriculum,
    CurriculumStage,
    RandomReachAvoid,
    all_reach_avoid_tasks,
    all_reach_tasks,
    encode_sequences,
    zones_curriculum,
)
from torchrl_stl.modules.deepltl import ReachAvoidEncoder, choose_sequences, make_deepltl_modules
from torchrl_stl.transforms.reach_avoid import ReachAvoidTransform

from mocks import LineEnv

PROPS = ("a", "b", "c")
COLORS = ("black", "red", "white", "yellow")
FORMULAS = [
    "a", "!a", "True", "False", "F a", "X a", "X X a | F (b & X c)", "!a U b", "F (a & F b)", "F a & F b",
    "!a U (b & (!c U a))", "a U (b U c)", "F (a | b) & (!c U a)", "(a | X b) U c", "F (a & (!b U c)) & F b",
    "!(a | b) U c", "a & X !a", "F a | (F b & X c)", "!b U ((a | c) & (!b U a))", "F (a & b)", "(F c) & (!c U (a & F b))",
]
ROOT = Path(__file__).resolve().parents[2]


def words(alphabet, max_len):
    for n in range(1, max_len + 1):
        yield from itertools.product(alphabet, repeat=n)


def truth(word, props=PROPS):
    return torch.tensor([[p in a for p in props] for a in word], dtype=torch.bool)


# ----- the DFA -------------------------------------------------------------------------------------
@pytest.mark.parametrize("text", FORMULAS)
def test_the_dfa_accepts_a_word_iff_the_formula_holds_on_it(text):
    f = parse(text)
    alphabet = zero_or_one(PROPS)
    dfa = DFA.from_formula(f, alphabet)
    for n in range(1, 5):
        ws = list(itertools.product(alphabet, repeat=n))
        ref = finite_trace_holds(f, torch.stack([truth(w) for w in ws]), PROPS).tolist()
        got = [dfa.accepts(w) for w in ws]
        assert got == ref, [(w, g) for w, g, r in zip(ws, got, ref) if g != r][:3]


@pytest.mark.parametrize("text", ["F (a & F b)", "!a U (b & (!c U a))", "F a & F b & F c"])
def test_the_minimised_dfa_accepts_the_same_words_with_no_two_equivalent_states(text):
    alphabet = zero_or_one(PROPS)
    full = DFA.from_formula(parse(text), alphabet, minimize=False)
    small = DFA.from_formula(parse(text), alphabet)
    assert len(small.states) <= len(full.states)
    assert all(full.accepts(w) == small.accepts(w) for w in words(alphabet, 4))
    # distinct states have distinct languages (on the words from them)
    lang = {s: tuple(small.accepting in small.run(w, s) for w in words(alphabet, 4)) for s in range(len(small.states))}
    assert len(set(lang.values())) == len(small.states)


def test_accepting_sink_and_dead_states():
    alphabet = zero_or_one(PROPS)
    dfa = DFA.from_formula(parse("!a U b"), alphabet)
    assert str(dfa.states[dfa.accepting]) == "True" and str(dfa.states[dfa.sink]) == "False"
    assert dfa.sink in dfa.dead and dfa.accepting not in dfa.dead and dfa.initial not in dfa.dead
    # a & b is never true when at most one proposition holds: the initial state is dead
    both = DFA.from_formula(parse("F (a & b)"), alphabet)
    assert both.initial in both.dead and both.sequences() == []
    # with every assignment as a letter it is not
    every = [frozenset(s) for n in range(4) for s in itertools.combinations(PROPS, n)]
    assert DFA.from_formula(parse("F (a & b)"), every).initial not in DFA.from_formula(parse("F (a & b)"), every).dead
    assert DFA.from_formula(parse("True"), alphabet).sequences() == [()]


@pytest.mark.parametrize("text", ["G !a", "F a & G !b", "!F a", "!(a U b)", "!X a", "a U G b"])
def test_formulas_outside_the_fragment_are_refused_in_one_line(text):
    with pytest.raises(NotCoSafeError) as e:
        DFA.from_formula(parse(text), zero_or_one(PROPS))
    assert isinstance(e.value, ValueError) and "\n" not in str(e.value) and "co-safe" in str(e.value)
    check_cosafe(parse("!(a | b) U c"))  # negation of a propositional formula is in


def test_dfa_errors_are_one_line():
    dfa = DFA.from_formula(parse("F a"), zero_or_one(PROPS))
    with pytest.raises(ValueError, match="not in the alphabet"):
        dfa.step(0, {"a", "b"})
    with pytest.raises(NotCoSafeError, match="alphabet is empty"):
        DFA.from_formula(parse("F a"), [])
    with pytest.raises(NotCoSafeError, match="does not close"):
        DFA.from_formula(parse("F (a & F (b & F c))"), zero_or_one(PROPS), max_states=2)


# ----- reach-avoid sequences -----------------------------------------------------------------------
def _reaches_acceptance_avoiding(dfa, start, blocked):
    seen, todo = {start}, [start]
    while todo:
        s = todo.pop()
        if s == dfa.accepting:
            return True
        for t in set(dfa.delta[s]) - seen - set(blocked):
            seen.add(t)
            todo.append(t)
    return False


@pytest.mark.parametrize("text", [t for t in FORMULAS if t not in ("False", "F (a & b)")])
def test_each_sequence_followed_is_accepted_and_its_avoid_sets_are_deepltls(text):
    f = parse(text)
    dfa = DFA.from_formula(f, zero_or_one(PROPS))
    seqs = dfa.sequences()
    assert seqs, text
    for seq in seqs:
        state, path = dfa.initial, [dfa.initial]
        for i, step in enumerate(seq):
            trans = dfa.transitions(state)
            loop = trans.get(state, frozenset())
            assert step.reach and not (step.reach & step.avoid) and not (loop & (step.reach | step.avoid))
            targets = {dfa.step(state, a) for a in step.reach}
            assert len(targets) == 1 and state not in targets  # one transition to another state
            for a in step.avoid:  # rejection, back onto the path, or no way on that stays off it
                t = dfa.step(state, a)
                assert t in dfa.dead or t in path or not _reaches_acceptance_avoiding(dfa, t, path), (seq_str(seq), a)
            state = targets.pop()
            path.append(state)
        assert state == dfa.accepting
        # followed with any reach letter, self-loop letters in between: accepted, and the formula holds
        for choice in itertools.product(*[sorted(s.reach, key=sorted) for s in seq]):
            word, st = [], dfa.initial
            for a in choice:
                loop = sorted(dfa.transitions(st).get(st, frozenset()), key=sorted)
                word += loop[:1]
                word.append(a)
                st = dfa.step(st, a)
            assert dfa.accepts(word) and bool(finite_trace_holds(f, truth(word)[None], PROPS)), (seq_str(seq), word)


def test_sequences_of_a_paper_task():
    """DeepLTL's zones task ``!(magenta | yellow) U (blue & F green)``, in the colours here."""
    dfa = DFA.from_formula(parse("!(red | yellow) U (black & F white)"), zero_or_one(COLORS))
    assert [seq_str(s) for s in dfa.sequences()] == [
        "(reach {black}, avoid {red, yellow}) (reach {white}, avoid {})"]
    one = DFA.from_formula(parse("F (red | white) & F black"), zero_or_one(COLORS))
    got = sorted(seq_str(s) for s in one.sequences())
    assert got == ["(reach {black}, avoid {}) (reach {red, white}, avoid {})",
                   "(reach {red, white}, avoid {}) (reach {black}, avoid {})"]


# ----- curriculum and encoding ---------------------------------------------------------------------
def test_task_lists_and_random_sequences():
    assert len(all_reach_tasks(1, COLORS)) == 4 and len(all_reach_tasks(2, COLORS)) == 12
    assert len(all_reach_avoid_tasks(1, COLORS)) == 12 and len(all_reach_avoid_tasks(2, COLORS)) == 72
    for t in all_reach_avoid_tasks(2, COLORS):
        assert t[0].reach not in (t[1].reach, t[1].avoid) and not (t[0].reach & t[0].avoid)
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        seq = RandomReachAvoid((1, 3), (1, 2), (0, 3))(COLORS, g)
        assert 1 <= len(seq) <= 3
        last = set()
        for st in seq:
            reach = {p for a in st.reach for p in a}
            avoid = {p for a in st.avoid for p in a}
            assert 1 <= len(reach) <= 2 and not (avoid & reach) and not (avoid & last)
            last = reach


def test_curriculum_stages_sampling_and_state():
    cur = Curriculum(COLORS, zones_curriculum(COLORS), seed=0)
    assert len(cur.stages) == 7 and cur.stage == 0
    tasks = cur.current.tasks
    assert not cur.update({tasks[0]: 1.0, tasks[1]: 0.5})  # min 0.5 < 0.8
    assert cur.current.success[tasks[2]] == 0.0  # unseen tasks count as failed
    draws = cur.sample(2000)
    # softmax(-success / 0.5): a task at success 1 is drawn e^2 times less often than one at 0
    n0, n2 = draws.count(tasks[0]), draws.count(tasks[2])
    assert 3 < n2 / n0 < 12, (n0, n2)
    state = cur.state_dict()
    again = Curriculum(COLORS, zones_curriculum(COLORS), seed=5)
    again.load_state_dict(state)
    assert again.sample(5) == cur.sample(5)
    assert cur.update({t: 0.9 for t in tasks}) and cur.stage == 1  # min 0.9 >= 0.8
    last = Curriculum(COLORS, zones_curriculum(COLORS))
    last.stage = 6
    assert not last.update({tasks[0]: 1.0}) and last.stage == 6
    with pytest.raises(ValueError, match="at least one stage"):
        Curriculum(COLORS, [])


def test_encoding():
    alphabet = zero_or_one(COLORS)
    seq = (ReachAvoidStep(frozenset({frozenset({"red"}), frozenset({"white"})})), ReachAvoidStep(
        frozenset({frozenset({"black"})}), frozenset({frozenset(), frozenset({"yellow"})})))
    sets, lens = encode_sequences([seq], alphabet, max_len=3)
    assert lens.tolist() == [2] and sets.shape == (1, 3, 2, 8)
    assert sets[0, 0, 0].nonzero().flatten().tolist() == [5, 6] and sets[0, 0, 1].nonzero().flatten().tolist() == [NULL]
    assert sets[0, 1, 0].nonzero().flatten().tolist() == [4] and sets[0, 1, 1].nonzero().flatten().tolist() == [3, 7]
    assert not sets[0, 2].any()
    with pytest.raises(ValueError, match="longer than max_len"):
        encode_sequences([seq], alphabet, max_len=1)
    with pytest.raises(ValueError, match="not in the alphabet"):
        encode_sequences([(ReachAvoidStep(frozenset({frozenset({"red", "white"})})),)], alphabet, max_len=2)


# ----- the transform -------------------------------------------------------------------------------
def _step_td(transform, seqs, inside):
    td = TensorDict({}, [len(seqs)])
    transform.set_sequences(td, seqs)
    nxt = TensorDict({"inside": inside, "reward": torch.zeros(len(seqs), 1),
                      "done": torch.zeros(len(seqs), 1, dtype=torch.bool),
                      "terminated": torch.zeros(len(seqs), 1, dtype=torch.bool),
                      "truncated": torch.zeros(len(seqs), 1, dtype=torch.bool)}, [len(seqs)])
    return transform._step(td, nxt)


def test_transform_reward_and_termination_on_zone_colours():
    t = ReachAvoidTransform(COLORS, None, max_len=4, seed=0)
    ra = all_reach_avoid_tasks(2, COLORS)[0]  # two steps
    one = all_reach_avoid_tasks(1, COLORS)[0]  # reach black, avoid red
    c = {k: torch.tensor([k == x for x in COLORS]) for k in COLORS}
    nothing = torch.zeros(4, dtype=torch.bool)
    first_reach = next(iter(ra[0].reach)), next(iter(ra[0].avoid))
    inside = torch.stack([c["black"], c["red"], nothing, c[next(iter(first_reach[0]))], c[next(iter(first_reach[1]))]])
    out = _step_td(t, [one, one, one, ra, ra], inside)
    assert out["reward"].flatten().tolist() == [1.0, -1.0, 0.0, 0.0, -1.0]
    assert out["terminated"].flatten().tolist() == [True, True, False, False, True]
    assert out["done"].flatten().tolist() == [True, True, False, False, True]
    assert out["ra_len"].tolist() == [0, 1, 1, 1, 2]
    # the two-step task moved on: its current step is now the second
    second, _ = encode_sequences([ra[1:]], t.alphabet, max_len=4)
    assert torch.equal(out["ra_sets"][3], second[0])
    assert out["ra_task"].tolist() == t.intern([one, one, one, ra, ra]).tolist()
    with pytest.raises(ValueError, match="not in the alphabet"):
        _step_td(t, [one], (c["black"] | c["red"])[None])


def test_transform_on_scripted_line_steps():
    """The line world: ``left`` at x < -0.7, ``right`` at x > 0.7; constant pushes."""
    base = LineEnv()(3, max_steps=60, seed=0)
    t = ReachAvoidTransform(base.colors, None, max_len=3, seed=0)
    env = TransformedEnv(base, t)
    check_env_specs(env)
    L, R = frozenset({frozenset({"left"})}), frozenset({frozenset({"right"})})
    seqs = [(ReachAvoidStep(L, R),), (ReachAvoidStep(R, L),), (ReachAvoidStep(L), ReachAvoidStep(R))]
    td = t.set_sequences(env.reset(), seqs)
    rewards, ended = torch.zeros(3), torch.zeros(3, dtype=torch.long)
    for k in range(60):
        # env 0 and 1 go left; env 2 goes left for 12 steps, then right
        a = torch.tensor([[-1.0], [-1.0], [-1.0 if k < 12 else 1.0]])
        td["action"] = a
        td = env.step(td)
        r = td["next", "reward"].flatten()
        new = (ended == 0) & td["next", "done"].flatten()
        rewards[new], ended[new] = r[new], k + 1
        if bool((ended > 0).all()):
            break
        td = step_mdp(td)
    assert rewards.tolist() == [1.0, -1.0, 1.0] and ended[2] > 12 > ended[0]


def test_transform_samples_from_the_curriculum_and_keeps_the_others_at_partial_reset():
    base = ZoneEnv([4], seed=0)
    cur = Curriculum(base.colors, zones_curriculum(base.colors), seed=0)
    env = TransformedEnv(base, ReachAvoidTransform(base.colors, cur, seed=0))
    td = env.reset()
    assert td["ra_len"].tolist() == [1, 1, 1, 1]
    before = td["ra_sets"].clone()
    td["_reset"] = torch.tensor([[True], [False], [False], [False]])
    again = env.reset(td, set_state=False)
    assert torch.equal(again["ra_sets"][1:], before[1:])
    assert all(env.transform.tasks[i] in cur.stages[0].tasks for i in again["ra_task"].tolist())


# ----- the encoder and the modules -----------------------------------------------------------------
def test_set_encoder_is_a_sum_over_members_and_the_gru_reads_last_to_first():
    torch.manual_seed(0)
    enc = ReachAvoidEncoder(8)
    members = [3, 5, 6]
    multi = torch.zeros(8)
    multi[members] = 1
    for perm in itertools.permutations(members):
        manual = enc.set_net(sum(enc.embedding.weight[i] for i in perm))
        assert torch.allclose(enc.set_embedding(multi), manual, atol=1e-6)
    sets = torch.rand(2, 4, 2, 8) > 0.5
    lens = torch.tensor([3, 2])
    out = enc(sets, lens)
    assert out.shape == (2, 32)
    padded = sets.clone()
    padded[0, 3], padded[1, 2:] = True, False  # padding steps do not matter
    assert torch.allclose(enc(padded, lens), out, atol=1e-6)
    x = enc.set_embedding(sets[0, :3]).flatten(-2)  # [3, 32]
    _, h = enc.rnn(x.flip(0)[None])  # last step first, the current one last
    assert torch.allclose(h[-1, 0], out[0], atol=1e-5)
    assert enc(sets[None], lens[None]).shape == (1, 2, 32)


def test_actor_critic_on_a_zone_rollout():
    base = ZoneEnv([3], seed=0, max_steps=20)
    t = ReachAvoidTransform(base.colors, Curriculum(base.colors, zones_curriculum(base.colors)), seed=0)
    env = TransformedEnv(base, t)
    av, actor, critic = make_deepltl_modules(base.obs_dim, t.vocab_size, base.action_spec_unbatched)
    td = env.rollout(5, actor)
    assert td["action"].shape == (3, 5, 2) and critic(td)["state_value"].shape == (3, 5, 1)
    assert torch.isfinite(td["action_log_prob"]).all()


def test_choose_sequences_takes_the_highest_value():
    critic = TensorDictModule(lambda s, n: -n[..., None].float() - 0.1 * s[..., 0, 1, 4:].sum(-1, keepdim=True),
                              in_keys=["ra_sets", "ra_len"], out_keys=["state_value"])
    dfa = DFA.from_formula(parse("F (red & F black) | F white"), zero_or_one(COLORS))
    cands = dfa.sequences()
    assert sorted(len(s) for s in cands) == [1, 2]
    td = TensorDict({"observation": torch.zeros(2, 45)}, [2])
    choice, values = choose_sequences(critic, td, [cands, cands[::-1]], zero_or_one(COLORS), max_len=4)
    assert [len(cands[choice[0]]), len(cands[::-1][choice[1]])] == [1, 1] and len(values[0]) == len(cands)
    with pytest.raises(ValueError, match="no candidate"):
        choose_sequences(critic, td, [cands, []], zero_or_one(COLORS), max_len=4)


# ----- the recipe ----------------------------------------------------------------------------------
def _tiny(**kw):
    from torchrl_stl.recipes.train_deepltl import DeepLTLConfig

    base = dict(num_envs=8, rollout=16, total_frames=8 * 16 * 3, max_steps=30, epochs=2, minibatch=64, eval_every=2,
                eval_episodes=8, final_eval_episodes=8, checkpoint_every=1, curriculum="test")
    return DeepLTLConfig(**{**base, **kw})


@pytest.fixture
def test_curriculum(monkeypatch):
    """Reach tasks, left at once (threshold 0), then random reach-avoid: the stage changes in the run."""
    from torchrl_stl.recipes import train_deepltl as rec

    monkeypatch.setitem(rec.CURRICULA, "test", lambda props: [
        CurriculumStage(tasks=all_reach_tasks(1, props), threshold=0.0, aggregate="min"),
        CurriculumStage(sampler=RandomReachAvoid(1, 1, (0, 1)))])


def test_training_killed_and_resumed_matches_an_uninterrupted_run(tmp_path, monkeypatch, test_curriculum):
    from torchrl_stl.recipes import skill_training
    from torchrl_stl.recipes.train_deepltl import load_deepltl, train_deepltl

    cfg = _tiny()
    whole = train_deepltl(cfg, tmp_path / "whole", progress=False, base=LineEnv())
    real, calls = skill_training.ppo_epochs, []

    def dies_in_the_third_update(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(skill_training, "ppo_epochs", dies_in_the_third_update)
    with pytest.raises(KeyboardInterrupt):
        train_deepltl(cfg, tmp_path / "cut", progress=False, base=LineEnv())
    monkeypatch.setattr(skill_training, "ppo_epochs", real)
    assert json.loads((tmp_path / "cut" / "deepltl" / "manifest.json").read_text())["batches"] == 2
    resumed = train_deepltl(cfg, tmp_path / "cut", resume=True, progress=False, base=LineEnv())
    a, b = load_deepltl(tmp_path / "whole"), load_deepltl(tmp_path / "cut")
    sa, sb = a.actor_value.state_dict(), b.actor_value.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)

    def strip(r):
        return {k: v for k, v in r.items() if k not in ("wall_s", "update_s")}

    assert strip(whole) == strip(resumed)
    rows = [strip(r) for r in torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)["state"]["history"]]
    rows2 = [strip(r) for r in torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=False)["state"]["history"]]
    assert rows == rows2 and rows[0]["stage"] == 0 and rows[-1]["stage"] == 1  # the curriculum moved on
    hist = (tmp_path / "cut" / "history.csv").read_text().strip().splitlines()
    assert len(hist) == 4 and "eval_success" in hist[0] and "stage" in hist[0]
    man = json.loads((tmp_path / "cut" / "deepltl" / "manifest.json").read_text())
    assert man["frames"] == cfg.total_frames and man["status"].startswith("budget")
    assert 0.0 <= man["in_distribution_success"] <= 1.0 and man["curriculum_stage"] == 1


def test_recipe_errors(tmp_path, test_curriculum):
    from torchrl_stl.errors import OptionError
    from torchrl_stl.recipes.train_deepltl import load_deepltl, load_deepltl_config, train_deepltl

    with pytest.raises(OptionError, match="unknown curriculum"):
        train_deepltl(_tiny(curriculum="nope"), tmp_path / "x", progress=False, base=LineEnv())
    with pytest.raises(OptionError, match="minibatch"):
        train_deepltl(_tiny(minibatch=10_000), tmp_path / "x", progress=False, base=LineEnv())
    train_deepltl(_tiny(total_frames=128, eval_every=0), tmp_path / "run", progress=False, base=LineEnv())
    with pytest.raises(ValueError, match="other settings") as e:
        train_deepltl(_tiny(total_frames=256, lr=1e-3), tmp_path / "run", resume=True, progress=False, base=LineEnv())
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="no DeepLTL policy"):
        load_deepltl(tmp_path / "x")
    with pytest.raises(OptionError, match="unknown DeepLTLConfig options"):
        load_deepltl_config(None, batch=3)


def test_shipped_config_is_the_papers_setting():
    from torchrl_stl.recipes.train_deepltl import DeepLTLConfig, load_deepltl_config

    cfg = load_deepltl_config(str(ROOT / "configs" / "deepltl.json"))
    assert cfg == DeepLTLConfig()  # the defaults are the paper's
    assert (cfg.num_envs * cfg.rollout, cfg.minibatch, cfg.epochs, cfg.total_frames) == (65536, 2048, 10, 15_000_000)
    assert (cfg.lr, cfg.gamma, cfg.lmbda, cfg.entropy, cfg.clip) == (3e-4, 0.998, 0.95, 0.003, 0.2)


def test_sequence_controller_follows_the_automaton_and_chooses_again_on_change():
    from torchrl_stl.modules.deepltl import SequenceController

    # a critic that prefers sequences whose current step reaches "left" (token 4)
    critic = TensorDictModule(lambda s: s[..., 0, 0, 4:5].float(), in_keys=["ra_sets"], out_keys=["state_value"])
    props = ("left", "right")
    dfas = [DFA.from_formula(parse(t), zero_or_one(props)) for t in ("F left & F right", "!right U left")]
    ctl = SequenceController(critic, dfas, props, max_len=3)
    td = TensorDict({"observation": torch.zeros(2, 1), "inside": torch.zeros(2, 2, dtype=torch.bool)}, [2])
    ctl.reset(td)
    assert [seq_str(s) for s in ctl.sequences] == ["(reach {left}, avoid {}) (reach {right}, avoid {})",
                                                   "(reach {left}, avoid {right})"]
    assert td["ra_len"].tolist() == [2, 1]
    td["inside"] = torch.tensor([[True, False], [False, True]])  # env 0 reaches left, env 1 violates
    ctl.update(td)
    assert [seq_str(s) for s in ctl.sequences[:1]] == ["(reach {right}, avoid {})"] and ctl.sequences[1] is None
    assert ctl.violated.tolist() == [False, True] and td["ra_len"].tolist() == [1, 0]
    td["inside"] = torch.tensor([[False, False], [False, False]])
    ctl.update(td)  # nothing changes
    assert td["ra_len"].tolist() == [1, 0]
    td["inside"] = torch.tensor([[False, True], [False, False]])
    ctl.update(td)
    assert ctl.accepted.tolist() == [True, False]
    with pytest.raises(ValueError, match="2 automata for a batch of 3"):
        ctl.reset(TensorDict({"observation": torch.zeros(3, 1)}, [3]))


def test_tiny_training_learns_to_follow_the_sequence(tmp_path):
    """Reach left / reach right on the line world: the policy must read the sequence to pick the side."""
    from torchrl_stl.recipes.train_deepltl import (
        DeepLTLConfig,
        deepltl_in_distribution_success,
        load_deepltl,
        train_deepltl,
    )

    cfg = DeepLTLConfig(num_envs=64, rollout=32, total_frames=64 * 32 * 12, max_steps=30, gamma=0.95, epochs=4,
                        minibatch=512, lr=3e-3, normalize_advantage=True, eval_every=0, final_eval_episodes=200,
                        checkpoint_every=6, curriculum="reach")
    torch.manual_seed(cfg.seed)
    base = LineEnv()(1)
    _, untrained, _ = make_deepltl_modules(base.obs_dim, 6, base.action_spec_unbatched)
    kw = dict(curriculum="reach", episodes=200, seed=7, max_steps=30, base=LineEnv())
    random = deepltl_in_distribution_success(untrained, **kw)
    train_deepltl(cfg, tmp_path, progress=False, base=LineEnv())
    trained = deepltl_in_distribution_success(load_deepltl(tmp_path).actor, **kw)
    assert trained["success_rate"] >= 0.9 and trained["success_rate"] > random["success_rate"] + 0.3, (trained, random)


def test_value_refinement_avoids_transitions_valued_far_below_the_path():
    """DeepLTL's refinement: a live transition whose best continuation is valued more than the
    threshold below the path's own value joins the step's avoid set."""
    dfa = DFA.from_formula(parse("F a & F b"), zero_or_one(PROPS))
    A = frozenset({frozenset({"a"})})

    def value(seqs):  # only "a, then b" is worth anything
        return [1.0 if len(s) == 2 and s[0].reach == A else 0.0 for s in seqs]

    plain = sorted(seq_str(s) for s in dfa.sequences())
    assert plain == ["(reach {a}, avoid {}) (reach {b}, avoid {})", "(reach {b}, avoid {}) (reach {a}, avoid {})"]
    refined = sorted(seq_str(s) for s in dfa.sequences(value=value, threshold=0.4))
    assert refined == ["(reach {a}, avoid {b}) (reach {b}, avoid {})", "(reach {b}, avoid {}) (reach {a}, avoid {})"]
    assert sorted(seq_str(s) for s in dfa.sequences(value=value, threshold=1.0)) == plain
