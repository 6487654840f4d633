"""Print the internal import graph: cycles, wrong-direction imports, library->CLI imports, modules over 500 lines (issue 12). Usage: python3 tools/imports.py [ROOT] [-v]"""
import ast, sys, pathlib, collections
root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ".")
pkgs = ("vinedata", "training", "skeleton", "vine")
mods = {}
for p in root.rglob("*.py"):
    rel = p.relative_to(root)
    if rel.parts[0] not in pkgs: continue
    name = ".".join(rel.with_suffix("").parts)
    if name.endswith(".__init__"): name = name[:-9]
    mods[name] = p
def resolve(cur, node):
    out = []
    if isinstance(node, ast.Import):
        for a in node.names: out.append(a.name)
    else:
        base = node.module or ""
        if node.level:
            parts = cur.split(".")
            ispkg = mods[cur].name == "__init__.py"
            parts = parts if ispkg else parts[:-1]
            parts = parts[: len(parts) - (node.level - 1)]
            base = ".".join(parts + ([base] if base else []))
        for a in node.names:
            full = base + "." + a.name
            out.append(full if full in mods else base)
    res = []
    for o in out:
        while o and o not in mods: o = o.rpartition(".")[0]
        if o: res.append(o)
    return res
g = collections.defaultdict(set)
for m, p in mods.items():
    tree = ast.parse(p.read_text())
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            for t in resolve(m, node):
                if t != m: g[m].add(t)
# cycles via tarjan
idx = {}; low = {}; st = []; on = set(); sccs = []; c = [0]
sys.setrecursionlimit(10000)
def sc(v):
    idx[v] = low[v] = c[0]; c[0] += 1; st.append(v); on.add(v)
    for w in g[v]:
        if w not in idx: sc(w); low[v] = min(low[v], low[w])
        elif w in on: low[v] = min(low[v], idx[w])
    if low[v] == idx[v]:
        comp = []
        while True:
            w = st.pop(); on.discard(w); comp.append(w)
            if w == v: break
        if len(comp) > 1: sccs.append(comp)
for v in list(mods):
    if v not in idx: sc(v)
print("cycles:", sccs if sccs else "none")
bad = [(a, b) for a in g for b in g[a] if a.split(".")[0] == "vinedata" and b.split(".")[0] in ("training", "skeleton", "vine")]
bad += [(a, b) for a in g for b in g[a] if a.split(".")[0] == "skeleton" and b.split(".")[0] in ("training", "vine")]
bad += [(a, b) for a in g for b in g[a] if a.split(".")[0] == "training" and b.split(".")[0] in ("skeleton", "vine")]
lib_cli = [(a, b) for a in g for b in g[a] if ".commands" not in a and not a.endswith("cli") and not a.startswith("vine") and (".commands" in b or b.endswith(".cli") or b.endswith("cli_util"))]
print("wrong direction:", bad or "none")
print("library -> CLI:", lib_cli or "none")
big = sorted(((sum(1 for _ in open(p)), m) for m, p in mods.items()), reverse=True)
print("over 500 lines:", [b for b in big if b[0] > 500] or "none")
if "-v" in sys.argv:
    for m in sorted(g): print(m, "->", sorted(g[m]))
