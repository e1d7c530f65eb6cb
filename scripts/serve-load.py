#!/usr/bin/env python3
# Issue 15 item 6, measured: the RSS of `wam serve` over N rollouts streamed to one page that
# reads everything (one after another, 200 steps each). Needs the `websockets` package from PyPI
# (`python3 -m venv /tmp/v && /tmp/v/bin/pip install websockets`); run from the repository root:
#   /tmp/v/bin/python scripts/serve-load.py 5        (WAM="path/to/other/wam" to measure another build)
import asyncio, json, os, re, subprocess, sys, threading, time
N = int(sys.argv[1]) if len(sys.argv) > 1 else 5
W = os.environ.get("WAM", "scripts/wam").split()
# Its output is not read: discard it, so that a full pipe cannot stall the server.
p = subprocess.Popen(W + ["serve", "--port", "18734"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
def rss():
    # the wam process is a child of the scripts/wam shell wrapper, or the process itself
    pids = [p.pid] + [int(x) for x in subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()]
    tot = 0
    for pid in pids:
        try:
            s = open(f"/proc/{pid}/status").read()
            tot = max(tot, int(re.search(r"VmRSS:\s+(\d+)", s).group(1)))
        except Exception:
            pass
    return tot / 1024
samples = []
stop = False
def sampler():
    t0 = time.time()
    while not stop:
        samples.append((time.time() - t0, rss()))
        time.sleep(1)
threading.Thread(target=sampler, daemon=True).start()
async def main():
    import websockets
    for _ in range(60):
        try:
            ws = await websockets.connect("ws://127.0.0.1:18734/ws", max_size=None)
            break
        except Exception:
            await asyncio.sleep(1)
    ends = []
    for i in range(N):
        await ws.send(json.dumps({"type": "rollout", "task": "table-bussing", "variant": "cup", "setting": "new", "seed": i}))
        while True:
            m = await ws.recv()
            if isinstance(m, str) and json.loads(m).get("type") == "score":
                ends.append(rss()); break
    print("RSS after each rollout (MB):", [round(x, 1) for x in ends])
    await ws.close()
asyncio.run(main())
stop = True
print("peak RSS (MB):", round(max(s[1] for s in samples), 1), "samples:", [round(s[1]) for s in samples[::5]])
p.terminate()
