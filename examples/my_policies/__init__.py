"""An example of a user's own policies, kept outside the project's packages."""
