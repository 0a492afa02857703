"""``msidm reproduce``: the paper's experiments with the calibrated model, number by number."""

from __future__ import annotations

from ._common import EXIT_CARE, EXIT_OK, UserError, add_posterior_options, finish, load_posterior


def add_parser(sub):
    r = sub.add_parser("reproduce", help="regenerate the paper's experiments with the calibrated model "
                                         "(figures and a report against every reported number)")
    r.add_argument("--out", default="reproduce", metavar="DIR", help="output folder (default ./reproduce)")
    r.add_argument("--preset", default="zhao2018", metavar="NAME|FILE.toml",
                   help="the design (default zhao2018, the calibrated preset)")
    r.add_argument("--quick", action="store_true", help="fewer cycles, currents, frequencies and posterior draws "
                                                        "(a smoke run)")
    add_posterior_options(r, "the calibration's posterior whose draws give the 50 %% and 90 %% bands (default: the "
                             "preset's own, zhao2018; other presets get no bands without it)",
                          "posterior draws run through the batch engine, 0 to the posterior's count (default 200, "
                          "--quick 16; 0: no bands)", lowest=0, seed_default=0)
    r.set_defaults(func=cmd_reproduce)
    return r


def outcome(report):
    """(exit code, reason): 5 if the report misses one of the paper's numbers (``reproduce.paper_misses``)."""
    from ..reproduce import paper_misses

    misses = paper_misses(report)
    if misses:
        return EXIT_CARE, f"{len(misses)} of the paper's results missed: " + "; ".join(misses)
    return EXIT_OK, None


def cmd_reproduce(args):
    from .._params import preset
    from .._validation import enable_x64

    preset(args.preset)  # a bad name fails here, before JAX starts
    post = None
    if args.posterior is not None:
        post = load_posterior(args.posterior, args.draws, lowest=0)
    elif args.draws:
        from ..reproduce import default_posterior

        default = default_posterior(args.preset)
        if default is None:
            raise UserError(f"argument --draws: preset {args.preset!r} has no shipped posterior; give --posterior FILE")
        if args.draws > default.n_draws:
            raise UserError(f"argument --draws: {args.draws} is outside the allowed range [0, {default.n_draws}] "
                            f"(the posterior holds {default.n_draws} draws)")
    enable_x64()
    from ..reproduce import reproduce

    report = reproduce(args.out, preset=args.preset, quick=args.quick, progress=args.progress,
                       log=(lambda msg: None) if args.quiet else print, posterior=post, draws=args.draws,
                       seed=args.seed)
    for row in report["rows"]:
        paper = "" if row["paper"] is None else f"  (paper {row['paper']:.4g} {row['unit']})"
        band = ""
        if "posterior" in row:
            from ..uncertainty import format_band

            band = "  posterior " + format_band(row["posterior"], lambda v: f"{v:.4g}") + f" {row['unit']}"
        print(f"{row['quantity']:<90s} {row['model']:.4g} {row['unit']}{paper}  [{row['basis'].split(' ')[0]}]{band}")
    post = report.get("posterior")
    if post:
        print(f"posterior bands: {post['draws']} draws x {len(post['conditions']['current_A'])} currents + "
              f"{len(post['conditions']['frequency_Hz'])} frequencies = {post['draw_lanes']} lanes "
              f"(+ {post['nominal_lanes']} nominal) in one engine run: compile {post['compile_seconds']:.1f} s, "
              f"run {post['seconds']:.1f} s")
        r = post.get("resampled") or {}
        if r:
            print(f"posterior draws: resampled by importance weight from {r['of']}: {r['distinct']} distinct, "
                  f"weights' effective sample size {r['weights_ess']:.1f}")
    return finish("reproduce", *outcome(report))
