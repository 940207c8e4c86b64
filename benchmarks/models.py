"""Model micro-benchmark: forward and forward+backward time per batch of every model, and jit compile times.

    python benchmarks/models.py --json FILE [--batch 32] [--size 64] [--repeats 20]

Default configs (mindjax.models), batch 32, 64x64 frames. For each module:

- vae:        forward = encode + sample + decode (`VAE.loss`); backward = grad of the loss
- imagery:    forward = one `ImageryModel.step` (LSTM 512 + MDN 5x128); backward = grad of the
              mixture NLL of that step's prediction
- perception: forward = `PerceptionCNN.features`; backward = grad of the multi-task loss
              (rgb + depth + semantic heads)
- question:   forward = `QuestionEncoder.encode` of 16-token questions; backward = grad of a sum
- navigator:  forward = one `Navigator.policy_step` (MIND input); backward = grad of the
              behaviour-cloning loss of a planner step plus the controller's log-likelihood
- pacman:     as navigator, `use_mind=False`
- qa:         forward = `QAModel.answer` over 5 frame features; backward = grad of the cross-entropy
- blindfold:  as qa, bag-of-words, no frames

Every function is `jax.jit`-ted; `compile_s` is `jit(f).lower(*args).compile()` wall time
(no persistent cache). Times are the median of `--repeats` calls after one warm-up, each
ending in `block_until_ready`; `ms` fields are milliseconds per batch. The JSON (also printed
to stdout) holds {"batch", "image_size", "models": {name: {"forward_ms", "forward_backward_ms",
"compile_forward_s", "compile_forward_backward_s", "params"}}, "environment"}.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

with contextlib.redirect_stdout(sys.stderr):
    import jax
    import jax.numpy as jnp
    import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, median_seconds, write_json  # noqa: E402

from mindjax.models import (  # noqa: E402
    PACMAN, VAE, Blindfold, ImageryModel, Navigator, NavigatorConfig, PerceptionCNN, PerceptionConfig, QAConfig, QAModel,
    QuestionEncoder,
    VAEConfig, log_prob,
)


def _cases(batch: int, size: int):
    key = jax.random.key(0)
    ks = iter(jax.random.split(key, 32))
    frames = jax.random.uniform(next(ks), (batch, size, size, 3))
    tokens = jax.random.randint(next(ks), (batch, 16), 1, 100).at[:, 10:].set(0)

    vae = VAE(VAEConfig(image_size=size))
    vp = vae.init(next(ks))
    yield "vae", vp, (lambda p, x, k: vae.loss(p, k, x, 4.0)[0]), (frames, next(ks))

    im = ImageryModel()
    ip = im.init(next(ks))
    carry = im.initial_carry((batch,))
    m = jax.random.normal(next(ks), (batch, 128))
    a = jax.random.randint(next(ks), (batch,), 0, 4)

    def im_fwd(p, carry, m, a):
        return im.step(p, carry, m, a)

    def im_loss(p, carry, m, a):
        _, mix = im.step(p, carry, m, a)
        return -jnp.mean(log_prob(mix, m))

    yield "imagery", ip, (im_fwd, im_loss), (carry, m, a)

    cnn = PerceptionCNN(PerceptionConfig(image_size=size))
    cp = cnn.init(next(ks))
    depth = jax.random.uniform(next(ks), (batch, size, size), maxval=8.0)
    labels = jax.random.randint(next(ks), (batch, size, size), 0, cnn.config.num_classes)
    yield "perception", cp, (lambda p, x, d, l: cnn.features(p, x), lambda p, x, d, l: cnn.loss(p, x, d, l)[0]), (frames, depth, labels)

    qe = QuestionEncoder()
    qp = qe.init(next(ks))
    yield "question", qp, (lambda p, t: qe.encode(p, t), lambda p, t: jnp.sum(qe.encode(p, t))), (tokens,)

    feat_dim = cnn.config.feature_dim  # the flattened perception map every reader projects itself
    feats = jax.random.normal(next(ks), (batch, feat_dim))
    qenc = jax.random.normal(next(ks), (batch, 128))
    mind = jax.random.normal(next(ks), (batch, 512))
    expert = jax.random.randint(next(ks), (batch,), 0, 4)
    for name, nav in (("navigator", Navigator(NavigatorConfig(image_dim=feat_dim))), ("pacman", PACMAN(image_dim=feat_dim))):
        np_ = nav.init(next(ks))
        pc = nav.initial_carry((batch,))
        mind_in = mind if nav.config.use_mind else None

        def nav_fwd(p, k, f, q, mi, e, nav=nav, pc=pc):
            return nav.policy_step(p, k, pc, f, q, mi)

        def nav_loss(p, k, f, q, mi, e, nav=nav, pc=pc):
            carry, logits, value = nav.planner_step(p, pc.planner, f, q, jnp.full(e.shape, nav.config.start_action), mi)
            c = nav.controller_step(p, nav.planner_hidden(carry), f, e)
            lp = jax.nn.log_softmax(logits)
            return (-jnp.mean(jnp.take_along_axis(lp, e[:, None], -1)) + jnp.mean(value**2)
                    - jnp.mean(jax.nn.log_softmax(c)[:, 1]))

        yield name, np_, (nav_fwd, nav_loss), (next(ks), feats, qenc, mind_in, expert)

    ff = jax.random.normal(next(ks), (batch, 5, feat_dim))
    mask = jnp.ones((batch, 5), bool)
    answers = jax.random.randint(next(ks), (batch,), 0, 172)
    qa_cfg = QAConfig(image_dim=feat_dim, image_positions=cnn.config.feature_positions)
    for name, qa in (("qa", QAModel(qa_cfg)), ("blindfold", Blindfold())):
        qap = qa.init(next(ks))

        def qa_fwd(p, f, mk, t, y, qa=qa):
            return qa.answer(p, f, mk, t)

        def qa_loss(p, f, mk, t, y, qa=qa):
            lp = jax.nn.log_softmax(qa.answer(p, f, mk, t))
            return -jnp.mean(jnp.take_along_axis(lp, y[:, None], -1))

        yield name, qap, (qa_fwd, qa_loss), (ff, mask, tokens, answers)


def _compile(fn, *args):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", metavar="FILE", help="write the results here (also printed to stdout)")
    p.add_argument("--batch", type=int, default=32, help="examples per batch (default 32)")
    p.add_argument("--size", type=int, default=64, help="frame side in pixels (default 64)")
    p.add_argument("--repeats", type=int, default=20, help="timed calls; the median counts (default 20)")
    p.add_argument("--only", default="", help="comma-separated model names (default: all)")
    args = p.parse_args(argv)
    only = {s for s in args.only.split(",") if s}

    models = {}
    for name, params, fns, inputs in _cases(args.batch, args.size):
        if only and name not in only:
            continue
        if callable(fns):  # one function: forward is the loss itself
            fwd, loss = fns, fns
        else:
            fwd, loss = fns
        grad = jax.value_and_grad(loss)
        f_c, f_s = _compile(fwd, params, *inputs)
        g_c, g_s = _compile(grad, params, *inputs)
        jax.block_until_ready(f_c(params, *inputs))
        jax.block_until_ready(g_c(params, *inputs))
        f_t, _ = median_seconds(lambda: jax.block_until_ready(f_c(params, *inputs)), args.repeats)
        g_t, _ = median_seconds(lambda: jax.block_until_ready(g_c(params, *inputs)), args.repeats)
        n_params = int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))
        models[name] = {
            "forward_ms": round(f_t * 1e3, 3),
            "forward_backward_ms": round(g_t * 1e3, 3),
            "compile_forward_s": round(f_s, 3),
            "compile_forward_backward_s": round(g_s, 3),
            "params": n_params,
        }
        print(f"{name}: {models[name]}", file=sys.stderr, flush=True)

    result = {
        "benchmark": "models",
        "batch": args.batch,
        "image_size": args.size,
        "resolution": f"{args.size}x{args.size}",
        "repeats": args.repeats,
        "models": models,
        "environment": environment(),
    }
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
