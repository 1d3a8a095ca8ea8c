"""``moldsim_path``: Mitsuba's ``path`` integrator with every light sampled at the first vertex.

Why it exists: the ring light is 16 point LEDs. The stock ``path`` integrator picks **one**
emitter per next-event sample, so a pixel's samples are split among the 16 LEDs (and the
ambient), and a glint that only one LED makes on the fibres' narrow highlight or on a
marker's fillet is estimated from ~1/17 of the pixel's samples: the heavy tail of the
render noise in the markers' boxes (``docs/rendering.md``). Mitsuba's stock integrators
have no "all lights per vertex" option (``direct``'s ``emitter_samples`` draws N emitters
at random, and it is direct light only), so this one is written here.

The estimator is path.cpp's (Mitsuba 3.x), unbiased the same way, with one change: at the
**first surface the camera ray hits**, next-event estimation loops over all of the scene's
emitters, each sampled with its own ``sample_direction`` (no selection probability);
deeper vertices pick one emitter as the stock integrator does. Multiple importance
sampling is kept consistent with that: an emitter hit by the BSDF sample leaving the first
vertex is weighted against that emitter's own direction pdf, one hit from a deeper vertex
against the scene's (selection probability included). Delta lights (the LEDs) need no
MIS. Polarization as path.cpp: ``Spectrum`` is a Mueller matrix (``*`` is its product),
the BSDF's local-frame matrices are turned to world frames with ``to_world_mueller``.

Two options, measured and off by default (``docs/rendering.md``): ``all_lights_depth`` (every
emitter sampled at the first N vertices, not only the first) and ``first_vertex_splits``
(N BSDF samples continue each path from the first vertex, each weighted 1/N; the MIS
weights stay the one-sample power heuristic, which still sums to one over the strategies).

The path loop is unrolled in Python (``max_depth`` is small and finite here: a JIT variant
traces it into one kernel); the loop over the emitters is a symbolic ``dr.while_loop``, so
the kernel holds one emitter call and one BSDF evaluation for all of them (unrolled over 17
emitters it took ~1 min to compile for every new scene, and ran 2x slower). Only the JIT (LLVM/CUDA) variants: the Python plugins need
them. ``tests/simgen/test_mitsuba_path.py`` checks it against ``path`` (same expectation,
from independent renders' scatter) and that it is less noisy where the LEDs glint.
"""

from __future__ import annotations

#: the deepest path the unrolled loop accepts (a kernel per depth level is traced)
MAX_UNROLLED_DEPTH = 16


def _mis_weight(drjit, pdf_a, pdf_b):
    """Power heuristic (exponent 2), as Mitsuba's ``mis_weight``: 0 where ``pdf_a`` is 0."""
    a2, b2 = pdf_a * pdf_a, pdf_b * pdf_b
    w = a2 / (a2 + b2)
    return drjit.select(drjit.isfinite(w), w, 0.0)


def register_path(mi, dr) -> None:
    """Register ``moldsim_path`` with the current variant (called by
    :func:`simgen.mitsuba_plugins.register`)."""

    class MoldsimPath(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.max_depth = int(props.get("max_depth", 4))
            self.rr_depth = int(props.get("rr_depth", 5))
            self.all_lights_depth = int(props.get("all_lights_depth", 1))
            self.first_vertex_splits = int(props.get("first_vertex_splits", 1))
            if not 1 <= self.max_depth <= MAX_UNROLLED_DEPTH:
                raise ValueError(f"moldsim_path: max_depth must be in [1, {MAX_UNROLLED_DEPTH}], got {self.max_depth}")

        def sample(self, scene, sampler, ray, medium, active):
            state = dict(ray=mi.Ray3f(ray), beta=mi.Spectrum(1.0), eta=mi.Float(1.0), active=mi.Bool(active),
                         prev_si=dr.zeros(mi.SurfaceInteraction3f), prev_pdf=mi.Float(1.0),
                         prev_delta=mi.Bool(True))
            return self._trace(scene, sampler, state, 0), mi.Bool(True), []

        def _trace(self, scene, sampler, state, depth):
            """The radiance (a Mueller matrix) of the path from vertex ``depth`` on, as
            path.cpp's loop (unrolled); at vertex 0 the BSDF sample is split
            ``first_vertex_splits`` ways, each continuation weighted by its share."""
            ctx = mi.BSDFContext()
            ray, beta, eta, active = state["ray"], state["beta"], state["eta"], state["active"]
            prev_si, prev_pdf, prev_delta = state["prev_si"], state["prev_pdf"], state["prev_delta"]
            result = mi.Spectrum(0.0)
            for depth in range(depth, self.max_depth):
                si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=depth == 0, active=active)
                # emission reached by the previous BSDF sample (or seen directly at depth 0)
                ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
                if depth == 0:
                    em_pdf = mi.Float(0.0)
                elif depth <= self.all_lights_depth:  # the previous vertex sampled every emitter on its own
                    em_pdf = ds.emitter.pdf_direction(prev_si, ds, active & ~prev_delta)
                else:
                    em_pdf = scene.pdf_emitter_direction(prev_si, ds, active & ~prev_delta)
                mis = _mis_weight(dr, prev_pdf, em_pdf)
                result += beta * ds.emitter.eval(si, active & (prev_pdf > 0.0)) * mis

                active_next = active & (depth + 1 < self.max_depth) & si.is_valid()
                if depth + 1 >= self.max_depth:
                    break
                bsdf = si.bsdf(ray)
                active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                if depth < self.all_lights_depth:
                    result = self._every_light(scene, sampler, si, bsdf, ctx, beta, result, active_em)
                else:
                    ds_em, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), True, active_em)
                    result = self._next_event(scene, si, bsdf, ctx, beta, result, active_em, ds_em, em_weight)

                splits = self.first_vertex_splits if depth == 0 else 1
                branches = []
                for _ in range(splits):
                    bs, bsdf_weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d(), active_next)
                    bsdf_weight = si.to_world_mueller(bsdf_weight, -bs.wo, si.wi)
                    b_beta = beta * bsdf_weight * (1.0 / splits)
                    b_eta = eta * bs.eta
                    b_active = mi.Bool(active_next)
                    beta_max = dr.max(mi.unpolarized_spectrum(b_beta)) * splits
                    b_active &= beta_max != 0.0
                    if depth + 1 >= self.rr_depth:  # Russian roulette, as path.cpp
                        rr_prob = dr.minimum(beta_max * b_eta * b_eta, 0.95)
                        b_beta[b_active] *= dr.rcp(rr_prob)
                        b_active &= sampler.next_1d() < rr_prob
                    branches.append(dict(ray=si.spawn_ray(si.to_world(bs.wo)), beta=b_beta, eta=b_eta,
                                         active=b_active, prev_si=dr.detach(si, True), prev_pdf=bs.pdf,
                                         prev_delta=mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)))
                if splits > 1:
                    for branch in branches:
                        result += self._trace(scene, sampler, branch, depth + 1)
                    return result
                b = branches[0]
                ray, beta, eta, active = b["ray"], b["beta"], b["eta"], b["active"]
                prev_si, prev_pdf, prev_delta = b["prev_si"], b["prev_pdf"], b["prev_delta"]
            return result

        def _every_light(self, scene, sampler, si, bsdf, ctx, beta, result, active):
            """Next-event estimation from every emitter of the scene, one sample each. A
            symbolic loop over the emitters (not a Python loop): the kernel then holds one
            emitter call and one BSDF evaluation, not one per light (unrolled, the kernel
            took ~1 min to compile for every new scene)."""
            emitters = scene.emitters_dr()
            count = dr.width(emitters)

            def body(k, sampler, result):
                emitter = dr.gather(mi.EmitterPtr, emitters, k, active)
                ds, em_weight = emitter.sample_direction(si, sampler.next_2d(), active)
                return k + 1, sampler, self._next_event(scene, si, bsdf, ctx, beta, result, active, ds, em_weight,
                                                        test_visibility=True)

            k0 = dr.opaque(mi.UInt32, 0, dr.width(active))
            result = mi.Spectrum(result)
            dr.make_opaque(result)  # literal zeros in the loop state would be re-recorded as constants
            _, _, result = dr.while_loop(state=(k0, sampler, result), cond=lambda k, *_: k < count,
                                         body=body, labels=("k", "sampler", "result"),
                                         label="moldsim_path: every light")
            return result

        @staticmethod
        def _next_event(scene, si, bsdf, ctx, beta, result, active, ds, em_weight, test_visibility=False):
            """Add one emitter sample's contribution (``em_weight`` = radiance / pdf; with
            ``test_visibility``, a sample from one emitter's own ``sample_direction``, whose
            shadow ray is tested here)."""
            active = active & (ds.pdf != 0.0)
            if test_visibility:
                active &= ~scene.ray_test(si.spawn_ray_to(ds.p), active)
            wo = si.to_local(ds.d)
            bsdf_val, bsdf_pdf = bsdf.eval_pdf(ctx, si, wo, active)
            bsdf_val = si.to_world_mueller(bsdf_val, -wo, si.wi)
            mis = dr.select(ds.delta, 1.0, _mis_weight(dr, ds.pdf, bsdf_pdf))
            return dr.select(active, result + beta * bsdf_val * em_weight * mis, result)

        def aov_names(self):
            return []

        def to_string(self):
            return (f"MoldsimPath[max_depth={self.max_depth}, every emitter at the first {self.all_lights_depth} "
                    f"vertices, {self.first_vertex_splits} BSDF sample(s) from the first]")

    mi.register_integrator("moldsim_path", lambda props: MoldsimPath(props))
