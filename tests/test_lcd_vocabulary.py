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
