"""Paired reduction of interaction time for a set of policies over the people who have every one of them, in a
range of people (the README's split of a study into the people a variant was designed on and the new ones).

    python studies/paired.py LEDGER[,LEDGER...] POLICY[,POLICY...] [BASE] [LO-HI]

Prints each policy's interaction median [p10, p90], error (the first pour's) and later pours (how many without
a push, how many with a "stop" reading), the error of every pour by person model (median, p90, pours over 5 %),
then each policy's paired
reduction (BASE - it) / BASE against BASE (default admittance_only): median, p10, share worse off, Wilcoxon p.
"""
import sqlite3, json, sys, numpy as np
from scipy.stats import wilcoxon
dbs = sys.argv[1].split(','); pols = sys.argv[2].split(',')
d = {}
for db in dbs:                                # several ledgers of the same people: their runs side by side
    for p, pol, s in sqlite3.connect(db).execute("select person, policy, summary_json from runs where status='done'"):
        d[(p, pol)] = json.loads(s)
lo_hi = [int(v) for v in sys.argv[4].split("-")] if len(sys.argv) > 4 else [0, 10**6]
people = sorted({p for p, _ in d if lo_hi[0] <= p <= lo_hi[1] and all((p, q) in d for q in pols)})
print(len(people), 'people with all of', pols)
for q in pols:
    x = np.array([d[(p, q)]['interaction_s'] for p in people]); e = np.array([abs(d[(p, q)]['rel_error']) for p in people])
    later = [r for p in people for r in d[(p, q)]['pours'][1:]]
    stops = 0                                 # later pours with a "stop" reading (the person stopped the stream)
    for p in people:
        s, b = d[(p, q)], [0.0]
        for r in s['pours']:
            b.append(b[-1] + r['task_s'])
        stops += sum(any(e['action'] == 'stop' and b[k] <= e['t'] < b[k + 1] for e in s['belief']['evidence'])
                     for k in range(1, len(s['pours'])))
    lp = np.array([r['interaction_s'] for r in later]) if later else np.array([np.nan])
    print(f"{q:18s} interaction median {np.median(x):5.1f} [{np.percentile(x,10):4.1f}, {np.percentile(x,90):5.1f}]  error median {100*np.median(e):.2f} % p90 {100*np.percentile(e,90):.1f} %  later: no push {np.sum(lp==0)}/{len(later)}, median {np.median(lp):.2f} s, with a stop {stops}")
    by_model = {}
    for p in people:
        for r in d[(p, q)]['pours']:
            by_model.setdefault(d[(p, q)]['person_model'], []).append(abs(r['rel_error']))
    print(f"{'':18s} every pour's error: " + ";  ".join(
        f"{m} {100*np.median(v):.2f} % p90 {100*np.percentile(v,90):.1f} % >5 %: {np.sum(np.array(v)>0.05)}/{len(v)}"
        for m, v in sorted(by_model.items())))
base = sys.argv[3] if len(sys.argv) > 3 else 'admittance_only'
for q in pols:
    if q == base: continue
    r = []; a=[]; b=[]
    for p in people:
        o = d[(p, base)]['interaction_s']; m = d[(p, q)]['interaction_s']
        a.append(o); b.append(m)
        if o > 0: r.append((o - m) / o)
    r = np.array(r)
    try: pv = wilcoxon(a, b).pvalue
    except Exception: pv = float('nan')
    print(f"{q:18s} vs {base}: reduction median {100*np.median(r):5.1f} %  p10 {100*np.percentile(r,10):6.1f} %  worse off {100*np.mean(r<0):3.0f} %  p {pv:.2g}")
