"""An end-to-end rating session through the web page (row arl-human), driven in headless
chromium, and its learning curve beside the programmed expert's.

Starts `hireps rate CONFIG` (default configs/arl_fivelink_person.toml: five-link
reaching, EPD, one seed) into `--out`, opens the page in Debian's chromium (Playwright)
and rates every query there: it waits for the page's rollout, reads the drawn scene
from the page's canvas data (the last frame's hand position and the red goal mark, what
a person sees), moves the slider to round(1000 - 100·distance + N(0, sd²)) clipped to
the slider's scale, and submits. It saves screenshots of the page at the first, the
`--shots` and the last query into `--figures`, then compares the run with `--seeds`
seeds of the same config rated by the programmed expert (`arl.rater = "programmed"`,
run into OUT/programmed) and plots both learning curves.

No person rated in this session: the script stands in for one, through the page's
own controls, so the row's mechanics (page, slider, the ratings file, resume, the
learning curve) are documented; whether a person's ratings behave like the programmed
expert's is not measured by it.

    .venv/bin/python scripts/arl_browser_session.py --out results/arl_human
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from rating_page_screenshot import CHROMIUM_ARGS  # noqa: E402


def rate_from_page(page, rng, sd, low, high) -> tuple[int, float, float]:
    """The query shown, the rating a rater judging the drawn hand-goal distance gives, and
    that distance."""
    scene = page.evaluate("""async () => {
        const r = await fetch('/api/query'); const q = (await r.json()).query;
        return {id: q.id, points: q.points, marks: q.marks};
    }""")
    hand = np.asarray(scene["points"])[-1, -1]  # the last frame's last joint
    goal = np.asarray(scene["marks"])[0]
    distance = float(np.linalg.norm(hand - goal))
    rating = float(np.clip(round(1000 - 100 * distance + sd * rng.standard_normal()), low, high))
    return int(scene["id"]), rating, distance


def session(config: Path, out: Path, figures: Path, shots: set[int], sd: float, chromium: str, seed: int):
    from playwright.sync_api import expect, sync_playwright

    cmd = [str(Path(sys.executable).parent / "hireps"), "rate", str(config), "--port", "0", "--out", str(out),
           "--no-progress"]
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    url = next(m.group(1) for line in p.stderr if (m := re.search(r"(http://127\.0\.0\.1:\d+/)", line)))
    threading.Thread(target=p.stderr.read, daemon=True).start()
    print(f"rating on {url}", flush=True)
    rng = np.random.default_rng(seed)
    given = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 900, "height": 660})
        page.goto(url)
        last = None
        while p.poll() is None:
            try:
                expect(page.locator("#submit")).to_be_enabled(timeout=1000)
            except AssertionError:
                continue
            low, high = (float(page.locator("#rating").get_attribute(k)) for k in ("min", "max"))
            qid, rating, distance = rate_from_page(page, rng, sd, low, high)
            page.wait_for_timeout(1200)  # the rollout animates
            page.locator("#rating").fill(f"{rating:g}")
            if qid == 0 or qid + 1 in shots:
                page.screenshot(path=str(figures / f"arl_human_query{qid + 1}.png"))
            last = page.screenshot()
            page.locator("#submit").click()
            expect(page.locator("#status")).to_contain_text(f"of query {qid + 1}")
            given.append({"query": qid + 1, "rating": rating, "distance": distance})
            print(f"query {qid + 1}: hand {distance:.2f} from the goal, rated {rating:g}", flush=True)
        browser.close()
    if last is not None:
        (figures / "arl_human_last_query.png").write_bytes(last)
    if p.wait() != 0:
        raise SystemExit(f"hireps rate ended with exit status {p.returncode}")
    return given


def programmed(config: Path, out: Path, seeds: int):
    subprocess.run([str(Path(sys.executable).parent / "hireps"), "run", str(config), "--set",
                    "arl.rater=programmed", "--seeds", str(seeds), "--out", str(out), "--no-progress"],
                   check=True, cwd=ROOT)


def plot(person: dict, expert: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, title in zip(axes, ("reward_eval", "queries"), ("true reward of the mean policy", "ratings so far")):
        e = expert[key]
        x = np.arange(1, e.shape[1] + 1)
        ax.plot(x, e.mean(0), color="#0072B2", label=f"programmed expert (sd 20), {len(e)} seeds")
        ax.fill_between(x, e.mean(0) - e.std(0), e.mean(0) + e.std(0), color="#0072B2", alpha=0.2)
        ax.plot(x, person[key][0], color="#D55E00", label="rated through the page (1 seed)")
        ax.set_xlabel("iteration")
        ax.set_title(title)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "arl_fivelink_person.toml")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "arl_human",
                    help="output folder (results/ is written only when named here)")
    ap.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    ap.add_argument("--shots", default="5", help="further queries to screenshot, comma-separated")
    ap.add_argument("--sd", type=float, default=20.0, help="noise of the stand-in's judgement")
    ap.add_argument("--seeds", type=int, default=10, help="seeds of the programmed expert to compare")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args(argv)
    from hireps_jax.experiment import store

    args.figures.mkdir(parents=True, exist_ok=True)
    given = session(args.config, args.out / "page", args.figures, {int(s) for s in args.shots.split(",") if s},
                    args.sd, args.chromium, args.seed)
    programmed(args.config, args.out / "programmed", args.seeds)
    person = store.read_npz(args.out / "page" / "group_000" / "metrics.npz")
    expert = store.read_npz(args.out / "programmed" / "group_000" / "metrics.npz")
    person = {k: np.asarray(person[k])[0] for k in ("reward_eval", "queries")}
    expert = {k: np.asarray(expert[k])[0] for k in ("reward_eval", "queries")}
    plot(person, expert, args.figures / "arl_human_curve.png")
    summary = {
        "config": str(args.config.relative_to(ROOT)), "ratings": given, "stand_in_sd": args.sd,
        "page": {"final_reward": float(person["reward_eval"][0, -1]), "ratings": int(person["queries"][0, -1])},
        "programmed": {"seeds": args.seeds,
                       "final_reward_mean": float(expert["reward_eval"][:, -1].mean()),
                       "final_reward_sd": float(expert["reward_eval"][:, -1].std(ddof=1)),
                       "ratings_mean": float(expert["queries"][:, -1].mean())},
        "ratings_file": str((args.out / "page" / "ratings.sqlite").relative_to(ROOT))
        if (args.out / "page").is_relative_to(ROOT) else str(args.out / "page" / "ratings.sqlite"),
    }
    tmp = args.out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    os.replace(tmp, args.out / "summary.json")
    print(json.dumps({k: v for k, v in summary.items() if k != "ratings"}, indent=1))


if __name__ == "__main__":
    main()
