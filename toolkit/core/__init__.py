"""Plumbing every stage uses: configuration, typed errors, atomic files, run folders, rigid transforms, worker pools."""
