"""``boiler-twin api-key new``: a named key of the REST API (api/identities.py).

A pydantic model per command, its flags built by pydantic-settings (boiler_twin.cli).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import CliSubCommand

from api.identities import KEY_ID, OWNER, KeyEntry, Role, add_to_file, hash_secret, new_secret
from boiler_twin.errors import run_subcommand


class ApiKeyNew(BaseModel):
    """Makes a key: prints its secret once, on stdout (give it to its holder: it is
    in no file), and writes only its scrypt hash, to --file (a keys file, TOML or .json;
    created 0600) or, without it, as the JSON entry for BOILER_TWIN_API_KEYS on stderr.
    Roles are cumulative: viewer < operator < engineer < admin. See docs/api.md#keys."""

    model_config = ConfigDict(extra="forbid")

    id: str = Field(pattern=KEY_ID, description="the key's name, not secret (letters, digits, _ -)")
    owner: str = Field(
        pattern=OWNER, description="the person or system holding it (letters, digits, . _ -)"
    )
    role: Role = Field(description="viewer, operator, engineer or admin")
    file: Path | None = Field(default=None, description="the keys file to add it to")

    def cli_cmd(self) -> None:
        secret = new_secret(self.id)
        entry = KeyEntry(id=self.id, owner=self.owner, role=self.role, hash=hash_secret(secret))
        if self.file is not None:
            add_to_file(self.file, entry)  # ValueError (one line) before any secret is shown
        print(secret, flush=True)
        if self.file is not None:
            print(f"key {self.id!r} ({self.role}, {self.owner}): its hash is in {self.file}",
                  file=sys.stderr)  # fmt: skip
        else:
            print(f"BOILER_TWIN_API_KEYS entry: {json.dumps(entry.model_dump())}", file=sys.stderr)


class ApiKeyCommand(BaseModel):
    """Named keys of the REST API (boiler-twin api), each with an owner and a role."""

    model_config = ConfigDict(extra="forbid")

    new: CliSubCommand[ApiKeyNew] = Field(
        description="make a key: its secret printed once, its hash written"
    )

    def cli_cmd(self) -> None:
        run_subcommand(self, "boiler-twin api-key")
