#!/usr/bin/env python3
"""Word-overlap check between instruction sets, for writing and for measuring.

Why: the author of a fresh set repeats himself across sessions (session 39:
102 of 240 drafts sat at a Jaccard word overlap of 0.6 or more with a line
already written, 19 of them word for word), and a measured line that nearly
repeats a corpus line flatters the figure measured on it. The exact guard of
`measured_sets` (case, punctuation and spacing only) misses reorderings such
as "Please accelerate briskly." against "Accelerate briskly, please.".

Two uses:

    # drafting: every line of DRAFT with a line of another set at >= 0.6
    python3 scripts/near_duplicates.py DRAFT.jsonl

    # measuring: the lines of SET with no line of a model's corpus at >= 0.75,
    # written to OUT (the corpus is the `corpus` list of the reader's
    # understanding.toml, or `tuned_corpus` of the language model's model.toml)
    python3 scripts/near_duplicates.py assets/instructions/sealed.jsonl \\
        --corpus assets/policy/understanding.toml:corpus --threshold 0.75 --far OUT.jsonl

    # drafting, second pass: the word pairs a draft shares with at most two
    # lines of the other sets (an idiom carried over by memory, such as
    # "get a wriggle on"), most of them worth a rewrite
    python3 scripts/near_duplicates.py DRAFT.jsonl --rare-pairs

The overlap is |A ∩ B| / |A ∪ B| over the sets of lower-case words. Our
choice of 0.6 for drafting (strict: it also flags lines that share a frame,
"jump into the next lane" / "ooze into the next lane") and 0.75 for measuring
(lines that differ by a word or two).
"""

import argparse
import glob
import json
import os
import re
import sys
import tomllib


def words(text):
    return frozenset(re.findall(r"[a-z']+", text.lower()))


def read_set(path):
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def corpus_lines(spec, root):
    """`FILE.toml:KEY` names a list of instruction files; else every set in assets/instructions."""
    if spec is None:
        files = sorted(glob.glob(os.path.join(root, "assets/instructions/*.jsonl")))
    else:
        toml_path, _, key = spec.partition(":")
        with open(toml_path, "rb") as f:
            files = [os.path.join(root, p) for p in tomllib.load(f)[key]]
    lines = []
    for path in files:
        for item in read_set(path):
            w = words(item["text"])
            if w:
                lines.append((w, item["text"], os.path.basename(path)))
    return lines


# Pairs made only of these say nothing about where a phrase came from.
COMMON = frozenset(
    "a an the i i'm i've we we're we've you you're it it's is are was be to of in on at for "
    "and or but so this that my me us our your just please can could would will no not don't "
    "do up off out get go bit with have has had all as they them there here what how like".split()
)


def pairs(text):
    ws = re.findall(r"[a-z']+", text.lower())
    return {(a, b) for a, b in zip(ws, ws[1:]) if a not in COMMON and b not in COMMON}


def rare_pairs(text, corpus, skip_file, most=2):
    """The word pairs of `text` that at most `most` lines of the corpus share, with those lines."""
    found = []
    for pair in sorted(pairs(text)):
        hits = [(ctext, cfile) for _, ctext, cfile, cpairs in corpus if cfile != skip_file and pair in cpairs]
        if 0 < len(hits) <= most:
            found.append((pair, hits))
    return found


def nearest(text, corpus, skip_file):
    w = words(text)
    best = (0.0, "", "")
    for cw, ctext, cfile in corpus:
        if cfile == skip_file:
            continue
        j = len(w & cw) / len(w | cw)
        if j > best[0]:
            best = (j, ctext, cfile)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("set", help="the instruction set (JSON lines) to check")
    ap.add_argument("--corpus", help="FILE.toml:KEY, the list of files to compare with")
    ap.add_argument("--threshold", type=float, default=0.6)
    ap.add_argument("--far", help="write the lines under the threshold here")
    ap.add_argument("--rare-pairs", action="store_true", help="list word pairs shared with at most two lines")
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    corpus = corpus_lines(args.corpus, root)
    own = os.path.basename(args.set)
    if args.rare_pairs:
        with_pairs = [(w, t, f, pairs(t)) for w, t, f in corpus]
        flagged = 0
        for item in read_set(args.set):
            found = rare_pairs(item["text"], with_pairs, own)
            flagged += bool(found)
            for (a, b), hits in found:
                shown = "; ".join(f"{t} ({f})" for t, f in hits)
                print(f"{a} {b} | {item['text']} | {shown}")
        print(f"{flagged} lines share a rare word pair", file=sys.stderr)
        return
    far, near = [], 0
    for item in read_set(args.set):
        j, ctext, cfile = nearest(item["text"], corpus, own)
        if j >= args.threshold:
            near += 1
            if not args.far:
                print(f"{j:.2f} | {item['text']} | {ctext} ({cfile})")
        else:
            far.append(item)
    if args.far:
        with open(args.far, "w", encoding="utf-8") as f:
            for item in far:
                f.write(json.dumps(item) + "\n")
    print(f"{near} of {near + len(far)} lines at >= {args.threshold}", file=sys.stderr)


if __name__ == "__main__":
    main()
