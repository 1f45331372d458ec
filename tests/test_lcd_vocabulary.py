import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from chimera.lcd.vocabulary import BowDatabase, Vocabulary, bow_score, hamming


def _clustered_descriptors(rng: np.random.Generator, centres: np.ndarray, n: int, flips: int):
    """Descriptors near given centres: each copy has ``flips`` random bits flipped."""
    idx = rng.integers(len(centres), size=n)
    bits = np.unpackbits(centres[idx], axis=1)
    for row in bits:
        row[rng.choice(256, flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1), idx


def test_hamming_matches_bit_count() -> None:
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (5, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (4, 32), dtype=np.uint8)
    ref = np.array([[np.unpackbits(x ^ y).sum() for y in b] for x in a])
    np.testing.assert_array_equal(hamming(a, b), ref)


def test_tree_separates_clusters_and_idf_downweights_common_words() -> None:
    rng = np.random.default_rng(1)
    centres = rng.integers(0, 256, (16, 32), dtype=np.uint8)
    images = []
    for k in range(20):
        # Each image holds its own two clusters plus cluster 0, which appears everywhere.
        own = centres[[1 + k % 15, 1 + (k + 7) % 15]]
        d, _ = _clustered_descriptors(rng, np.vstack([own, centres[:1]]), 90, flips=8)
        images.append(d)
    voc = Vocabulary.train(images, branching=4, depth=3, seed=0)
    test, labels = _clustered_descriptors(rng, centres, 400, flips=8)
    words = voc.quantize(test)
    # Descriptors of one cluster fall in one word far more often than not (purity > 90 %).
    purity = sum(np.bincount(words[labels == c]).max() for c in range(16)) / len(test)
    assert purity > 0.9
    common_word = np.bincount(words[labels == 0]).argmax()
    assert voc.idf[common_word] < 0.2 * np.median(voc.idf)


def test_scores_and_database_agree_with_brute_force() -> None:
    rng = np.random.default_rng(2)
    images = [rng.integers(0, 256, (200, 32), dtype=np.uint8) for _ in range(12)]
    voc = Vocabulary.train(images, branching=6, depth=3, seed=0)
    bows = [voc.transform(d) for d in images]
    for b in bows:
        assert abs(sum(b.values()) - 1.0) < 1e-12
        assert abs(bow_score(b, b) - 1.0) < 1e-12
    db = BowDatabase(block_size=4)
    for b in bows[:10]:
        db.add(b)
    scores = db.query(bows[10], max_entry=6)
    assert set(scores) <= set(range(7))
    for i, s in scores.items():
        assert abs(s - bow_score(bows[10], bows[i])) < 1e-12


def test_save_load_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (100, 32), dtype=np.uint8) for _ in range(5)]
    voc = Vocabulary.train(images, branching=4, depth=2)
    voc.save(tmp_path / "v.npz")
    back = Vocabulary.load(tmp_path / "v.npz")
    np.testing.assert_array_equal(back.quantize(images[0]), voc.quantize(images[0]))
    np.testing.assert_array_equal(back.idf, voc.idf)


def test_deterministic_save_reproduces_the_file_byte_for_byte(tmp_path) -> None:
    rng = np.random.default_rng(4)
    images = [rng.integers(0, 256, (60, 32), dtype=np.uint8) for _ in range(4)]
    Vocabulary.train(images, branching=3, depth=2).save(tmp_path / "a.npz")
    Vocabulary.train(images, branching=3, depth=2).save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


REPO = Path(__file__).resolve().parents[1]


def test_training_data_is_disjoint_from_every_evaluation_set() -> None:
    from chimera.lcd.training import TRAINING_SEEDS

    # every seed a test, a benchmark or a README figure evaluates on is written in those files:
    # no number there may fall in the training range (the README names the range itself as
    # "70000–70399" where it describes the vocabulary: that mention is no evaluation)
    here = Path(__file__).resolve()
    sources = [p for p in REPO.glob("tests/*.py") if p.resolve() != here]
    sources += REPO.glob("benchmarks/*.py")
    texts = [p.read_text() for p in sources]
    span = f"{TRAINING_SEEDS[0]}–{TRAINING_SEEDS[-1]}"
    texts.append((REPO / "README.md").read_text().replace(span, "").replace("_", ""))
    used = {int(n) for t in texts for n in re.findall(r"(?<![\w.])\d+(?![\w.])", t)}
    assert len(used) > 50  # the scan sees the seeds (0, 1, 101, 611, ...)
    assert {0, 1, 101, 611} <= used
    assert not used & set(TRAINING_SEEDS), sorted(used & set(TRAINING_SEEDS))
    assert min(TRAINING_SEEDS) > 10_000
    # and the images come from another generator: the synthetic worlds are never loaded
    code = (
        "import sys; from chimera.lcd.training import dead_leaves_image; dead_leaves_image(70000);"
        "print(any(m.startswith('chimera.datasets') for m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip() == "False", out.stderr


def test_dead_leaves_images_are_a_pure_function_of_the_seed_and_full_of_corners() -> None:
    from chimera.lcd.training import dead_leaves_image
    from chimera.lcd.vocabulary import orb_descriptors

    a, b, c = dead_leaves_image(70_001), dead_leaves_image(70_001), dead_leaves_image(70_002)
    assert a.shape == (480, 752) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 20
    assert 30 < a.mean() < 225 and a.std() > 20
    assert all(len(d) == 800 for d in orb_descriptors([a, c]))


def test_shipped_vocabulary_is_the_full_tree() -> None:
    from chimera.lcd import default_vocabulary
    from chimera.lcd.vocabulary import DEFAULT_VOCABULARY

    voc = default_vocabulary()
    assert 9000 <= voc.num_words <= 10_000  # branching 10, depth 4
    assert np.isfinite(voc.idf).all() and (voc.idf >= 0).all()
    assert DEFAULT_VOCABULARY.stat().st_size < 600_000  # it ships in the wheel
