//! Reader for this format (in progress).
