"""The editor side of the language: a Pygments lexer (``lexer``), the words it and the
TextMate grammar highlight (``words``), and the language server behind ``shire lsp``
(``server``, on pygls: ``pip install 'shire-dsl[lsp]'``)."""
