"""The GFIE on-disk format and conventions shared by synthgaze and gtd."""
