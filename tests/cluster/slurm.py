"""A one-node Slurm cluster on localhost, in a directory of its own: Debian's munged,
slurmctld and slurmd, configured there (free ports, state, spool, logs), started as children
and stopped on exit. For the tests (slurm_test.py) and the benchmark (bench/slurm_sweep.py);
it needs root (the daemons run as SlurmUser=root) and the packages slurmctld, slurmd,
slurm-client and munge.

    with LocalSlurm(dir, cpus=2) as c:
        subprocess.run(["sbatch", ...], env=c.env)
"""

import os
import signal
import socket
import subprocess
import time

DAEMONS = ["/usr/sbin/munged", "/usr/sbin/slurmctld", "/usr/sbin/slurmd", "/usr/bin/sbatch",
           "/usr/sbin/mungekey"]


def missing():
    """What this machine lacks to start the cluster (empty: nothing)."""
    why = [f"{d} is not installed" for d in DAEMONS if not os.path.exists(d)]
    if os.geteuid() != 0:
        why.append("not root (the daemons run as SlurmUser=root)")
    return why


def free_ports(n):
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def wait(what, cond, timeout, every=0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(every)
    raise TimeoutError(f"{what}: not within {timeout} s")


class LocalSlurm:
    def __init__(self, root, cpus=None):
        self.root = os.path.abspath(root)
        self.cpus = cpus or os.cpu_count()
        self.children = []
        self.host = socket.gethostname().split(".")[0]
        self.conf = os.path.join(self.root, "slurm.conf")
        self.env = dict(os.environ, SLURM_CONF=self.conf)

    def path(self, *p):
        return os.path.join(self.root, *p)

    def __enter__(self):
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc):
        self.stop()

    def start(self):
        for d in ["munge", "state", "spool", "log"]:
            os.makedirs(self.path(d), exist_ok=True)
        os.chmod(self.path("munge"), 0o700)
        key = self.path("munge", "munge.key")
        subprocess.run(["/usr/sbin/mungekey", "--create", f"--keyfile={key}", "--force"],
                       check=True, capture_output=True)
        sock = self.path("munge", "socket")
        self.spawn(["/usr/sbin/munged", "--foreground", "--force", f"--socket={sock}",
                    f"--key-file={key}", f"--pid-file={self.path('munge', 'pid')}",
                    f"--log-file={self.path('log', 'munged.log')}",
                    f"--seed-file={self.path('munge', 'seed')}"], "munged")
        wait("munged's socket", lambda: os.path.exists(sock), 10)
        ctld, node = free_ports(2)
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2**20
        with open(self.conf, "w") as f:
            f.write(f"""ClusterName=quadstack-test
SlurmctldHost={self.host}(127.0.0.1)
SlurmctldPort={ctld}
SlurmdPort={node}
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={sock}
SlurmUser=root
SlurmdUser=root
StateSaveLocation={self.path('state')}
SlurmdSpoolDir={self.path('spool')}
SlurmctldPidFile={self.path('slurmctld.pid')}
SlurmdPidFile={self.path('slurmd.pid')}
SlurmctldLogFile={self.path('log', 'slurmctld.log')}
SlurmdLogFile={self.path('log', 'slurmd.log')}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
ReturnToService=2
SchedulerType=sched/backfill
MinJobAge=3600
NodeName={self.host} NodeAddr=127.0.0.1 CPUs={self.cpus} RealMemory={mem // 2} State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
""")
        self.spawn(["/usr/sbin/slurmctld", "-D", "-i", "-f", self.conf], "slurmctld")
        self.spawn(["/usr/sbin/slurmd", "-D", "-f", self.conf, "-N", self.host], "slurmd")
        wait("the node idle in sinfo", self.idle, 60, every=0.2)

    def spawn(self, argv, name):
        out = open(self.path("log", f"{name}.out"), "w")
        c = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=self.env,
                             start_new_session=True)
        self.children.append((name, c))
        return c

    def idle(self):
        for name, c in self.children:
            if c.poll() is not None:
                raise RuntimeError(f"{name} exited ({c.returncode}): {self.log(name)}")
        o = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True,
                           env=self.env)
        return o.returncode == 0 and o.stdout.strip() == "idle"

    def log(self, name):
        for p in [self.path("log", f"{name}.out"), self.path("log", f"{name}.log")]:
            try:
                with open(p) as f:
                    tail = f.read()[-2000:]
                if tail.strip():
                    return tail
            except OSError:
                pass
        return "(no log)"

    def job_state(self, job):
        """A job's state (every task's, for an array): COMPLETED, FAILED, PENDING, ..."""
        o = subprocess.run(["scontrol", "show", "job", "-o", str(job)], capture_output=True,
                           text=True, env=self.env)
        states = []
        for line in o.stdout.splitlines():
            for field in line.split():
                if field.startswith("JobState="):
                    states.append(field.split("=", 1)[1])
        return states

    def wait_done(self, job, timeout):
        """Wait until every task of `job` ended; their states."""
        ended = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY",
                 "BOOT_FAIL", "DEADLINE", "PREEMPTED"}
        return wait(f"job {job} to end",
                    lambda: (lambda s: s if s and all(x in ended for x in s) else None)(
                        self.job_state(job)), timeout, every=0.2)

    def stop(self):
        # Jobs first (slurmd leaves a running job's tasks behind when it stops): cancelled,
        # and waited for until the queue is empty (bounded).
        if any(n == "slurmctld" and c.poll() is None for n, c in self.children):
            subprocess.run(["scancel", "--user", "root"], env=self.env, capture_output=True,
                           timeout=30)
            try:
                wait("the queue to empty", lambda: subprocess.run(
                    ["squeue", "-h"], env=self.env, capture_output=True, text=True,
                    timeout=10).stdout.strip() == "", 30, every=0.2)
            except (TimeoutError, subprocess.TimeoutExpired):
                pass
        for name, c in reversed(self.children):
            if c.poll() is None:
                try:
                    os.killpg(c.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + 10
        for name, c in self.children:
            try:
                c.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(c.pid, signal.SIGKILL)
                c.wait()
        self.children = []
