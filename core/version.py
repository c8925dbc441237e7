"""The wavebench version, in the ground floor so that every layer (and every file written) can say it."""

VERSION = "0.1.0"
