"""Image retrieval: each image's most similar images, by a vocabulary tree.

The tree is the user's (``--vocab-tree``) or is built from the set's own descriptors (a sample
from every image, k-means with COLMAP's :class:`pycolmap.VisualIndex`), since none can be
downloaded here. COLMAP's vocabulary-tree pair generator then indexes every image and
queries each for its nearest ones: pairs grow as images times ``per_image``, not as images
squared, so a survey's loop closures (the diver back over the bow) cost as much per image at
3,000 images as at 30.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import atomic
from ..core.colmap import native_stderr_muted, pycolmap

log = logging.getLogger(__name__)

#: Visual words of a tree built here for up to 1,000 images; it doubles with each doubling of
#: the images past that, up to ``MAX_WORDS``. Building costs samples x words (faiss's
#: k-means): 1,024 words from 41k descriptors take about 13 s on 2 cores, 4,096 from 164k
#: about 2 minutes.
BASE_WORDS, MAX_WORDS = 1024, 8192
#: Sampled descriptors per visual word: faiss's k-means asks for at least 39.
DESCRIPTORS_PER_WORD = 40
#: k-means iterations and restarts (COLMAP's 100 and 3 cost 30x more for a set's own
#: descriptors, where the tree is thrown away after one run).
KMEANS_ITERATIONS, KMEANS_ROUNDS = 10, 1
#: Features per image the tree indexes and queries with (the largest-scale ones first, as
#: COLMAP keeps them): retrieval needs the image's gist, not all its keypoints.
MAX_FEATURES = 4000
#: Size of the Hamming embedding of each descriptor (COLMAP's default).
EMBEDDING_DIM = 64


@dataclass(frozen=True)
class Retrieval:
    """Pairs of image ids ``(a, b)``, ``a < b``, each image with its most similar ones; the
    tree used, whether it was built here, and the seconds it took (building included)."""

    pairs: list[tuple[int, int]]
    tree: Path
    built: bool
    seconds: float


def words_for(images: int) -> int:
    """Visual words of a tree built for a set of ``images`` images (see :data:`BASE_WORDS`)."""
    if images < 1:
        raise ValueError(f"need images to build a vocabulary tree, got {images}")
    words = BASE_WORDS
    while words < MAX_WORDS and images >= 1000 * words // BASE_WORDS:
        words *= 2
    return words


def build_tree(database: Path, tree: Path, *, seed: int = 0, threads: int = -1) -> Path:
    """A vocabulary tree from a seeded sample of every image's descriptors in ``database``,
    written atomically to ``tree``."""
    rng = np.random.default_rng(seed)
    with pycolmap.Database.open(str(database)) as db:
        images = [im.image_id for im in db.read_all_images()
                  if db.exists_descriptors(im.image_id)]
        if not images:
            raise ValueError(f"{database}: no descriptors to build a vocabulary tree from")
        words = words_for(len(images))
        per_image = -(-DESCRIPTORS_PER_WORD * words // len(images))
        sample = []
        for image_id in sorted(images):
            data = np.asarray(db.read_descriptors(image_id).data)
            if len(data) > per_image:
                data = data[np.sort(rng.choice(len(data), per_image, replace=False))]
            sample.append(data)
    descriptors = np.concatenate(sample).astype(np.float32)
    build = pycolmap.VisualIndex.BuildOptions()
    build.num_visual_words = min(words, max(64, len(descriptors) // DESCRIPTORS_PER_WORD))
    build.num_iterations = KMEANS_ITERATIONS
    build.num_rounds = KMEANS_ROUNDS
    build.num_threads = threads
    index = pycolmap.VisualIndex.create(descriptors.shape[1], EMBEDDING_DIM)
    with native_stderr_muted():  # faiss: "please provide at least N training points" for
        # the tree's coarse level (64 clusters of the words), expected at this size
        index.build(build, pycolmap.FeatureDescriptorsFloat(pycolmap.FeatureExtractorType.SIFT,
                                                            descriptors))
    with atomic.atomic_path(tree) as staging:
        index.write(str(staging))
    return tree


def similar_pairs(database: Path, per_image: int, *, tree: Path, user_tree: bool = False,
                  queries: list[str] | None = None, seed: int = 0,
                  threads: int = -1) -> Retrieval:
    """Each image of ``database`` (or each image named in ``queries``) paired with its
    ``per_image`` most similar images among all of them.

    ``tree``: the tree to use when ``user_tree``, else where the tree built here is written.
    """
    if per_image < 1:
        raise ValueError(f"per_image must be >= 1, got {per_image}")
    start = time.perf_counter()
    if not user_tree:
        tree.parent.mkdir(parents=True, exist_ok=True)
        build_tree(database, tree, seed=seed, threads=threads)
    pairing = pycolmap.VocabTreePairingOptions()
    pairing.vocab_tree_path = str(tree)
    pairing.num_images = per_image + 1  # an image finds itself first
    pairing.max_num_features = MAX_FEATURES
    pairing.num_threads = threads
    with pycolmap.Database.open(str(database)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        query_ids = [] if queries is None else [ids[q] for q in queries]  # [] queries all
        found = pycolmap.VocabTreePairGenerator(pairing, db, query_ids).all_pairs() \
            if queries != [] else []
    pairs = sorted({(min(a, b), max(a, b)) for a, b in found if a != b})
    return Retrieval(pairs, tree, not user_tree, time.perf_counter() - start)
