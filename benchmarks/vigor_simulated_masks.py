"""Simulated predicted masks for the vigor study (docs/vigor.md): truth with cane errors.

Per image: each cane instance is missed with probability 0.2 (thin canes a network
loses) and cane edges wobble (vinedata.clouds.dilation.degrade_edges, 1 px outward, 1.5 px
amplitude); missed or shrunk cane pixels become background.

Usage: python benchmarks/vigor_simulated_masks.py DATASET.h5 OUT_MASKS.h5 SEED
"""
import sys
import numpy as np
from vinedata import format as F
from vinedata.clouds.dilation import degrade_edges
from vinedata.masks import write_masks_file
from vinedata.store import VineFile

src, out, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
rng = np.random.default_rng(seed)
pred = {}
with VineFile(src) as vf:
    for scan in vf.scans():
        for pair in scan.pairs:
            cls = scan.truth_classes(pair).copy()
            inst = scan.truth_instances(pair)
            for i in range(cls.shape[0]):
                c, ins = cls[i], inst[i]
                cane = c == F.CANE
                ids = np.unique(ins[cane])
                missed = ids[rng.random(len(ids)) < 0.2]
                keep = cane & ~np.isin(ins, missed)
                deg = degrade_edges(keep, rng, offset_px=1.0, amplitude_px=1.5)
                c[cane & ~deg] = F.BACKGROUND
                c[deg & (c == F.BACKGROUND)] = F.CANE
            pred.setdefault(scan.scan_id, {})[pair] = cls
write_masks_file(out, src, pred, params={"simulated": "degrade_edges(1,1.5)+miss 0.2 of cane instances", "seed": seed}, created_by="degrade.py")
print("wrote", out)
