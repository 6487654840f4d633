"""Compare two vine demo output folders: every HDF5 dataset array, every text file, every PNG. Usage: python tools/cmp_demo.py BEFORE AFTER"""
import sys, pathlib, hashlib, h5py, numpy as np, re
a, b = map(pathlib.Path, sys.argv[1:3])
fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
print("only in", a, sorted(map(str, fa - fb)))
print("only in", b, sorted(map(str, fb - fa)))
def h5cmp(x, y):
    diffs = []
    with h5py.File(x) as f, h5py.File(y) as g:
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        gn = []
        g.visititems(lambda n, o: gn.append(n) if isinstance(o, h5py.Dataset) else None)
        if set(names) != set(gn): diffs.append(f"dataset names differ: {sorted(set(names)^set(gn))[:5]}")
        for n in sorted(set(names) & set(gn)):
            u, v = f[n][()], g[n][()]
            if u.shape != v.shape or u.dtype != v.dtype: diffs.append(f"{n}: {u.shape}{u.dtype} vs {v.shape}{v.dtype}")
            elif u.dtype.kind in "fc":
                if not np.array_equal(u, v, equal_nan=True):
                    diffs.append(f"{n}: max |diff| {np.nanmax(np.abs(u.astype(float)-v.astype(float)))}")
            elif not np.array_equal(u, v): diffs.append(f"{n}: {int(np.sum(u != v)) if u.shape else 'scalar'} elements differ")
    return diffs
for rel in sorted(fa & fb):
    x, y = a / rel, b / rel
    if x.suffix == ".h5":
        d = h5cmp(x, y)
        print(f"{rel}: {'identical arrays' if not d else '; '.join(d[:6]) + (f' (+{len(d)-6})' if len(d) > 6 else '')}")
    elif x.read_bytes() == y.read_bytes():
        print(f"{rel}: identical bytes")
    elif x.suffix in (".md", ".html", ".json", ".csv", ".txt", ".log"):
        num = re.compile(r"\d+\.\d+ ?s\b|\(\d+\.\d+ s|\d+\.\d s/scan")
        lx = [l for l in x.read_text().splitlines()]
        ly = [l for l in y.read_text().splitlines()]
        dl = [(i, p, q) for i, (p, q) in enumerate(zip(lx, ly)) if p != q]
        print(f"{rel}: {len(dl)} differing lines of {len(lx)}/{len(ly)}")
        for i, p, q in dl[:8]:
            print(f"   - {p[:160]}\n   + {q[:160]}")
    else:
        print(f"{rel}: bytes differ ({x.stat().st_size} vs {y.stat().st_size})")
