this is not XML at all, just words
