"""Where a cache lives: a local folder or a prefix on an object store, given as a path or an fsspec URL.

`locate` turns `cache.zarr`, `/data/cache.zarr`, `file:///data/cache.zarr`, `s3://bucket/prefix/cache.zarr` or
`gs://bucket/cache.zarr` into a `Location`: the fsspec filesystem that reaches it, the path on that filesystem,
and the zarr store of the cache. Everything that creates, opens, resumes, removes or packs a cache goes through
it, so local disk and object stores share one code path.

Credentials and endpoints come from the environment, read by the store's own client: for S3 botocore reads
AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY (or AWS_PROFILE), AWS_DEFAULT_REGION and AWS_ENDPOINT_URL (an
S3-compatible store other than AWS), which s3fs passes on; gcsfs reads GOOGLE_APPLICATION_CREDENTIALS.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import posixpath
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import fsspec
from fsspec.core import split_protocol
from zarr.abc.store import Store
from zarr.core.sync import sync as zarr_sync
from zarr.storage import FsspecStore, LocalStore

from .errors import HodorError, describe

LOCAL_PROTOCOLS = (None, "file", "local")

REMOTE_OPTIONS: dict[str, Any] = {"use_listings_cache": False}
"""fsspec options of every remote filesystem. Zarr writes through its own (asynchronous) filesystem instance, so a
listing cached by another instance would miss its objects: packing and resuming must see the store as it is."""

CREDENTIALS = {
    "s3": "AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (or AWS_PROFILE), and AWS_ENDPOINT_URL for an S3-compatible store other than AWS",
    "gs": "GOOGLE_APPLICATION_CREDENTIALS",
    "hf": "HF_TOKEN for a private repository, with the hub reachable (HF_HUB_OFFLINE unset)",
}
"""What to set, per protocol, when a store cannot be reached."""


@dataclass(frozen=True)
class Location:
    """A cache's place (or an array's, inside a cache) and the fsspec filesystem that reaches it."""

    url: str
    """As given, a local path or a URL: what messages name."""
    fs: fsspec.AbstractFileSystem
    """Synchronous filesystem for whole-folder operations (exists, rm, mv, find)."""
    path: str
    """The location on `fs`: an absolute path on local disk, `bucket/prefix` on an object store."""
    protocol: str | None
    """The URL's protocol; None for a plain local path."""

    def __str__(self) -> str:
        return self.url

    @property
    def is_local(self) -> bool:
        return self.protocol in LOCAL_PROTOCOLS

    @property
    def absolute(self) -> str:
        """The location independent of the working directory (a resolved path, or the URL): what records keep."""
        return str(Path(self.path).resolve()) if self.is_local else self.fs.unstrip_protocol(self.path)

    @property
    def name(self) -> str:
        """The last component, such as `cache.zarr`."""
        return posixpath.basename(self.path.rstrip("/"))

    @property
    def bucket(self) -> str:
        """What holds a remote path: the bucket (or container) of an object store, its first component; on the
        Hugging Face hub (hf://) the repository, `datasets/user/name` (or `user/name` for a model's)."""
        parts = self.path.split("/")
        if self.protocol == "hf":
            return "/".join(parts[:3] if parts[0] in ("datasets", "spaces") else parts[:2])
        return parts[0]

    def join(self, *parts: str) -> Location:
        """The location of `parts` (slash-separated names) inside this one."""
        return Location(posixpath.join(self.url, *parts), self.fs, posixpath.join(self.path, *parts), self.protocol)

    def suffixed(self, suffix: str) -> Location:
        """The location beside this one whose name ends in `suffix` as well."""
        return Location(self.url + suffix, self.fs, self.path + suffix, self.protocol)

    def exists(self) -> bool:
        """Whether anything is stored here. On an object store the bucket must exist and be readable: a missing
        bucket, missing credentials or an unreachable endpoint are a one-line HodorError naming the fix."""
        if self.is_local:
            return self.fs.exists(self.path)
        try:
            self.fs.info(self.bucket)
        except FileNotFoundError:
            raise HodorError(f"bucket {self.bucket!r} of {self.url} does not exist: create it, or fix the URL") from None
        except Exception as exc:  # each store's client raises its own types (botocore's NoCredentialsError, ...)
            hint = CREDENTIALS.get(self.protocol, f"the credentials the {self.protocol} filesystem reads")
            raise HodorError(f"cannot reach {self.url} ({describe(exc, 100)}): check the URL and set {hint}") from None
        return self.fs.exists(self.path)

    def store(self, read_only: bool = False) -> Store:
        """The zarr store rooted here: zarr's LocalStore on local disk, its FsspecStore on an object store."""
        if self.is_local:
            return LocalStore(self.path, read_only=read_only)
        store = FsspecStore.from_url(self.absolute, storage_options=REMOTE_OPTIONS, read_only=read_only)
        if self.protocol in ("s3", "s3a"):
            _own_s3_client(store.fs, self.bucket)
        return store

    def remove(self) -> None:
        """Delete whatever is stored here (a folder with its contents, or a file); nothing when nothing is."""
        if self.fs.exists(self.path):
            self.fs.rm(self.path, recursive=True)


def _own_s3_client(fs, bucket: str) -> None:
    """Open the S3 client of zarr's (asynchronous) filesystem once, before zarr's first reads, and close it at exit.

    s3fs takes a client without an HTTP session yet for a closed one and makes a new client on every request
    until one request has gone through (S3FileSystem.set_session), so zarr's concurrent first reads of a group's
    metadata each make their own, and the ones dropped are never closed (s3fs #1025); nor does zarr 3.4 close the
    one it keeps (zarr-python #2901). Each prints "Unclosed client session" when the process ends. fsspec hands
    every store of the same URL and options made in one thread the same filesystem, so this runs once per process.
    """
    if fs._s3 is not None:
        return

    async def first_request() -> None:
        await fs.set_session()
        await fs._call_s3("head_bucket", Bucket=bucket)

    zarr_sync(first_request())
    # atexit runs the last registered first: this runs before zarr stops its event loop, registered on import.
    atexit.register(lambda: zarr_sync(fs._s3creator.__aexit__(None, None, None)))


def locate(cache: str | Path | Location) -> Location:
    """The Location of a local path or fsspec URL (a Location is returned as it is).

    An unknown protocol, or one whose filesystem package is not installed, is a one-line HodorError; nothing is
    read from the store yet (see `Location.exists`).
    """
    if isinstance(cache, Location):
        return cache
    url = str(cache)
    protocol, _ = split_protocol(url)
    try:
        fs, path = fsspec.url_to_fs(url, **({} if protocol in LOCAL_PROTOCOLS else REMOTE_OPTIONS))
    except ValueError as exc:  # fsspec: "Protocol not known: ..."
        raise HodorError(f"{url}: {describe(exc)}; give a local path or a URL of a filesystem fsspec knows, such as s3://bucket/cache.zarr") from None
    except ImportError as exc:  # a known protocol whose package is missing, such as gcsfs for gs://
        raise HodorError(f"{url}: {exc}") from None
    if protocol not in LOCAL_PROTOCOLS and not path.split("/", 1)[0]:
        raise HodorError(f"{url} names no bucket: give one, like {protocol}://bucket/cache.zarr")
    return Location(url, fs, path, protocol)


HUB_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[\w.-]+")
"""A Hugging Face hub id, `user/name`, of a model or a dataset: what a path that is no local folder is read as."""

DATASET_CACHES = "hodor"
"""A dataset's own folder of caches, beside its meta/ and data/: `hodor precompute` writes ROOT/hodor/<preset>.zarr
unless told another place, and the LeRobot policy trains from the one cache there unless told another."""


def dataset_cache(root: Path, preset: str) -> Path:
    """Where the cache of the dataset at `root` made with `preset` goes by default."""
    return root / DATASET_CACHES / f"{preset}.zarr"


def find_dataset_cache(root: Path) -> Path:
    """The one cache in the dataset's own folder of caches (ROOT/hodor/*.zarr); none or several is a HodorError."""
    found = sorted((root / DATASET_CACHES).glob("*.zarr"))
    if not found:
        raise HodorError(f"the dataset {root} has no cache in {root / DATASET_CACHES}: make one with `hodor precompute --dataset {root}`, "
                         "or name a cache made elsewhere (cache)")
    if len(found) > 1:
        raise HodorError(f"the dataset {root} has {len(found)} caches ({', '.join(p.name for p in found)}): name the one to train on (cache)")
    return found[0]


@contextlib.contextmanager
def writer_lock(location: Location) -> Iterator[None]:
    """Hold the one writer's lock of a local cache (an exclusive flock on the hidden file .<name>.lock beside it,
    which stays there; the kernel drops the lock when the process ends, however it ends); a second writer stops
    with a one-line HodorError. An object store has no such lock: two writers of one prefix are not kept apart."""
    if not location.is_local:
        yield
        return
    path = Path(location.path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f".{path.name}.lock", "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise HodorError(f"another hodor precompute is writing {path}: wait for it to end, or choose another `out`") from None
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)

